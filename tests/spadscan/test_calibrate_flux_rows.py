"""The calibration's flux keeps only the rows a macro-pixel's solution reads (issue 13).

``RunModel.base_flux`` drops the rows of SPADs outside the macro-pixel and its 8-neighbour
crosstalk halo: on the TMF8829's 64 x 64 SPADs that is 4060 of 4096 SPADs' rows, which every
effect (a timing tail convolves each row) paid for. The expected histogram must be the same,
bit for bit, with crosstalk on and off and with each laser-side effect.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import optics
from spadscan import calibrate as cal
from spadscan.cli import main
from spadscan.measurement import read_measurement

LOG = Path(__file__).resolve().parents[2] / "data/real/tmf8829/tmf8829_log_1770799073.json.gz"


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> list[cal.RunModel]:
    d = tmp_path_factory.mktemp("rows")
    data = json.loads(gzip.decompress(LOG.read_bytes()))
    data["Result_Set"] = data["Result_Set"][:1]
    log = d / "one.json.gz"
    log.write_bytes(gzip.compress(json.dumps(data).encode()))
    out = d / "one.h5"
    assert main(["import", "tmf8829", str(log), "--out", str(out), "-q",
                 "--set", "numerics.rays=3000"]) == 0  # fmt: skip
    m = read_measurement(out)
    keep = [r for r in m.runs if int(r.attrs["zone_column"]) in (0, 8)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cal.build_models(dataclasses.replace(m, runs=tuple(keep)), seed=0, rays=3000)


def _full_flux(m: cal.RunModel):
    c = m.config
    return optics.photon_flux(
        m.response, c.laser, c.ambient, c.filter, c.instrument, time_step_s=c.numerics.time_step_s
    )


EFFECTS = [
    [],
    [("timing_tail", {"fraction": 0.2, "tau_s": 1.5e-9})],
    [("ghost", {"delay_s": 1.3e-9, "ratio": 0.2})],
    [("stray_light", {"delay_s": 1.2e-9, "photons_per_cycle": 1e-3})],
]


@pytest.mark.parametrize("crosstalk", [0.0, 0.02])
def test_the_kept_rows_give_the_same_histogram(models, crosstalk: float) -> None:
    nuis = {"s_sig": 1.3, "s_bg": 0.9, "t_off": 2e-11}
    for m0 in models:
        cfg = m0.config.replace(
            "spad", crosstalk_h=crosstalk, crosstalk_v=crosstalk, crosstalk_d=crosstalk / 2
        )
        kept = cal.RunModel(m0.run, cfg, m0.response, m0.macro)
        full = cal.RunModel(m0.run, cfg, m0.response, m0.macro)
        f_all = _full_flux(full)
        full.cache["flux"] = f_all
        f_kept = kept.base_flux()
        n_spad = int(f_all.layout.n_spad)
        assert n_spad == 4096 and f_kept.n_rows < f_all.n_rows
        # the SPADs kept: the macro-pixel's 16 and at most 20 neighbours
        assert 16 < np.unique(f_kept.row_spad_index()).size <= 36
        for eff in EFFECTS:
            a = kept.expected(nuis, eff)
            b = full.expected(nuis, eff)
            assert a.max() > 0
            np.testing.assert_array_equal(a, b, err_msg=f"{m0.run.name} {eff} xt={crosstalk}")
