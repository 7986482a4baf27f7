"""The TMF8829's crosstalk at the reference time, fitted as stray light (issue 13).

Every zone histogram of the log has a small peak in bin 3, the reference peak's bin
(docs/real_data.md): light that reaches the zones inside the module at the reference time.
``stray_light`` is the catalogue's effect for it, so its screen fit on the 16 zones of a few
frames must improve the statistic and put the path within half a bin (408 ps) after the
reference. Before the start scan kept its starts off the limits, the scan started this fit
at delay 0 (a bound, where the residual peak at -55 ps was clipped) and at 20 x the
amplitude, and the trust-region fit stopped there, 4e5 worse than the baseline.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import pytest

from spadscan import calibrate as cal
from spadscan.cli import main
from spadscan.measurement import read_measurement

LOG = Path(__file__).resolve().parents[2] / "data/real/tmf8829/tmf8829_log_1770799073.json.gz"
FRAMES = (120, 141, 162, 183)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> list[cal.RunModel]:
    out = tmp_path_factory.mktemp("t29") / "log.h5"
    assert main(["import", "tmf8829", str(LOG), "--out", str(out), "-q"]) == 0
    m = read_measurement(out)
    runs = tuple(r for r in m.runs if int(r.attrs["frame_number"]) in FRAMES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cal.build_models(dataclasses.replace(m, runs=runs), seed=0, rays=3000)


def test_the_reference_time_crosstalk_is_fitted_as_stray_light(models) -> None:
    base = cal.fit(models)
    structure = cal.residual_structure(models, base)
    c = cal.fit_candidate("stray_light", models, base, structure)
    bin_s = float(models[0].run.bin_s)
    assert c.delta_ic > cal.DEFAULT_THRESHOLD, (c.delta_ic, base.statistic)
    assert 0.0 < c.params["delay_s"] < 0.5 * bin_s, c.params
    assert c.params["photons_per_cycle"] > 4 * c.param_errors["photons_per_cycle"], c.params
