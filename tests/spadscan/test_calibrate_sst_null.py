"""Issue 12, SST goodness of fit on clean data: the noise model must include the trace's error.

Every synthetic file traces its own optical response (50 000 rays: 3 % error on the
macro-pixel's power ratio, 11-20 % per SPAD) and so does the calibration; an SST run's
10^6-10^7 level counts resolve that difference. Clean replicas, each made with a trace
of its own (as ``synth-measurement`` makes them), fitted with the calibration's own
trace, must then give chi2/dof 1 within the chi-square's spread (docs/calibration.md,
SST p-value). Without the trace scales (``calibrate.trace_priors``) and the traced
shares' covariance (``RunModel.trace_share_covariance``) the white run alone gave
chi2 855 on 98 dof at these settings.
"""

from __future__ import annotations

import dataclasses
import math

from spadscan import calibrate as cal
from spadscan.cli import main
from spadscan.measurement import read_measurement

PLAN = (
    'cycles = 10000\narchitecture = "sst"\n'
    '[[runs]]\nname = "white_2m"\ndistance_m = 2.0\nreflectivity = 0.99\n'
    '[[runs]]\nname = "black_2m"\ndistance_m = 2.0\nreflectivity = 0.1\n'
)
SETS = ["--set", "tdc.window_s=40e-9", "--set", "numerics.rays=50000"]
REPLICAS = 5


def test_clean_sst_replicas_traced_apart_fit_with_chi2_per_dof_one(tmp_path) -> None:
    """Five clean two-run SST files (a bright white and a black target, each file traced
    with its own seed), all fitted with one calibration trace (another seed): the sum of
    the baseline chi2 within 4 sigma of its degrees of freedom (null: chi2 with that many
    dof, sigma = sqrt(2 dof)), and no file's p-value below 1e-4."""
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    paths = []
    for k in range(REPLICAS):
        path = tmp_path / f"clean{k}.h5"
        rc = main(["synth-measurement", "--plan", str(plan), *SETS, "--seed", str(40 + k),
                   "--out", str(path), "-q"])  # fmt: skip
        assert rc == 0
        paths.append(path)
    models = cal.build_models(read_measurement(paths[0]), seed=7)
    assert len(cal.trace_priors(models)) == 2  # two geometries: one scale each
    total = dof = 0.0
    p_values = []
    for path in paths:
        runs = {r.name: r for r in read_measurement(path).runs}
        for m in models:  # the same calibration trace, this replica's counts and attrs
            m.run = dataclasses.replace(m.run, histogram=runs[m.run.name].histogram)
        g = cal.gof(models, cal.fit(models))
        total += g["statistic"]
        dof += g["dof"]
        p_values.append(g["p_value"])
    assert abs(total - dof) < 4.0 * math.sqrt(2.0 * dof), (total, dof, p_values)
    assert min(p_values) > 1e-4, p_values
