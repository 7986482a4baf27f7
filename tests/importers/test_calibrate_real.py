"""Calibration of scene runs, several macro-pixels and processed values (issue 13).

- A scene run of a flat mesh traces what the plane run of the same plane traces: each zone's
  power ratio within the Monte-Carlo error of independent plane traces (4 sigma).
- A TMF8820 capture becomes 9 models sharing one trace, each on its own zone's row;
  ``--holdout`` by the capture's name holds out its 9; ``predict`` gives one entry per capture
  with per-macro-pixel lists.
- The processed-value variance estimator recovers the variance of scaled Poisson values
  (mean over seeds within 4 standard errors of the truth).
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from spadscan import calibrate as cal
from spadscan.calibrate_scene import processed_variance
from spadscan.cli import main
from spadscan.measurement import Measurement, Run, instrument_config_toml, read_measurement

DATA = Path(__file__).resolve().parents[2] / "data" / "real"
TMF8820 = DATA / "tmf8820_lcspc"
RAYS = 4000


@pytest.fixture(scope="module")
def capture_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("tmf8820")
    src = TMF8820 / "pyramid__pyramid.json"
    sliced = folder / src.name
    sliced.write_text(json.dumps(json.loads(src.read_text())[:2]))
    out = folder / "two.h5"
    argv = ["import", "tmf8820", str(sliced), "--mesh", str(TMF8820 / "pyramid__pyramid2.stl"),
            "--out", str(out), "-q"]  # fmt: skip
    assert main(argv) == 0
    return out


def test_a_capture_is_nine_models_on_one_trace(capture_file: Path) -> None:
    m = read_measurement(capture_file)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = cal.build_models(m, seed=0, rays=RAYS)
    assert len(models) == 18
    for i, run in enumerate(m.runs):
        mine = models[9 * i : 9 * i + 9]
        assert [x.run.name for x in mine] == [f"{run.name}.mp{k}" for k in range(9)]
        assert [x.macro for x in mine] == list(range(9))
        assert all(x.response is mine[0].response for x in mine)  # one trace per capture
        for k, x in enumerate(mine):
            np.testing.assert_array_equal(x.counts, np.asarray(run.histogram)[k])
    assert models[0].response is not models[9].response
    # holding out a capture holds out its nine zones
    (fold,) = cal.holdout_sets(models, m.runs[1].name)
    assert fold == list(range(9, 18))


def test_predict_lists_per_macro_pixel(capture_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.json"
    assert main(["predict", str(capture_file), "--json", str(out), "-q"]) == 0
    doc = json.loads(out.read_text())
    assert [r["name"] for r in doc["runs"]] == ["capture_000", "capture_001"]
    for r in doc["runs"]:
        assert len(r["peak_bin_measured"]) == 9 and len(r["peak_bin_predicted"]) == 9
        assert len(r["range_bias_m"]) == 9 and r["dof"] > 0


def test_a_scene_run_traces_what_the_plane_run_traces(tmp_path: Path) -> None:
    """A flat mesh at 0.3 m seen along +z: the scene path against the plane path."""
    from raycast.brdf import lambertian
    from raycast.targets import plane_target
    from spadscan.build import instrument_from_config
    from spadscan.config import load_config, resolve_config
    from spadscan.histogram import trace_plane_response

    cfg = resolve_config(load_config("tmf8820", None, ["target.distance_m=0.3"]))
    beam = instrument_from_config(cfg).beam
    plane = plane_target(0.3, lambertian(0.5), origin=beam.origin, direction=beam.direction)
    plane.mesh.export(tmp_path / "plane.stl")
    (tmp_path / "plane.toml").write_text('mesh = "plane.stl"\ndefault = "grey_target"\n')
    hist = np.zeros((9, 128), dtype=np.int64)
    common = {"architecture": "multi_event", "n_cycles": 1000, "bin_s": cfg.tdc.bin_s}
    runs = (
        Run(name="scene", histogram=hist, scene="plane.toml", pose=np.eye(4), **common),
        Run(name="plane", histogram=hist, distance_m=0.3, reflectivity=0.5, **common),
    )
    m = Measurement(
        config_toml=instrument_config_toml("tmf8820"), runs=runs, path=tmp_path / "x.h5"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = cal.build_models(m, seed=0, rays=RAYS)
        scene = models[0].response.power_ratio_per_macro_pixel()
        pconf = cfg.replace("numerics", rays=RAYS)
        planes = np.array(
            [
                trace_plane_response(
                    pconf, rng=np.random.default_rng(100 + s)
                ).power_ratio_per_macro_pixel()
                for s in range(6)
            ]
        )
    mean, sd = planes.mean(0), planes.std(0, ddof=1)
    # the scene trace and the mean of 6 plane traces differ by sd * sqrt(1 + 1/6)
    assert np.all(np.abs(scene - mean) < 4 * sd * np.sqrt(1 + 1 / 6))
    assert np.all(sd > 0) and np.all(scene > 0)
    # the expected histograms peak in the same bin in every zone
    nuis = {"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in range(9):
            a, b = models[k].expected(nuis), models[9 + k].expected(nuis)
            assert int(np.argmax(a)) == int(np.argmax(b))


def test_the_processed_variance_of_scaled_poisson_values() -> None:
    """h = g x Poisson(lambda) with a slowly varying lambda: V = g h, i.e. slope g, floor 0."""
    g = 0.3
    lam = np.linspace(50.0, 500.0, 3000)
    slopes = []
    for seed in range(20):
        h = g * np.random.default_rng(seed).poisson(lam)
        v = processed_variance(h)
        slopes.append((v[-1] - v[0]) / (h[-1] - h[0]))
    s = np.array(slopes)
    assert abs(s.mean() - g) < 4 * s.std(ddof=1) / np.sqrt(s.size)


def test_processed_runs_are_in_the_datas_units(tmp_path: Path) -> None:
    """The believed model carries the data's integral; the statistic is the Gaussian one."""
    f = sorted((DATA / "wisc_irf").glob("20190209_deer_high_mu__free__irf_*.npy"))[0]
    out = tmp_path / "irf.h5"
    assert main(["import", "tcspc-irf", str(f), "--out", str(out), "-q"]) == 0
    m = read_measurement(out)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (model,) = cal.build_models(m, seed=0, rays=2000)
        nuis = {"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0}
        mu = model.expected(nuis)
    h = model.counts
    assert mu.sum() == pytest.approx(np.clip(h, 0, None).sum(), rel=1e-9)
    v = processed_variance(h)
    assert cal.deviance(model, mu) == pytest.approx(float(np.sum((h - mu) ** 2 / v)))
    from spadscan.calibrate_fit import residuals

    assert float(np.sum(residuals(model, mu) ** 2)) == pytest.approx(cal.deviance(model, mu))
    z = cal.normalised_residuals(model, mu)
    np.testing.assert_allclose(z, (h - mu) / np.sqrt(v))
    # the peak lands at the target's return, where the importer put the measured one
    assert abs(int(np.argmax(mu)) - int(np.argmax(h))) <= 4
    assert dataclasses.is_dataclass(model)
