"""Issue 12, calibration: hide an effect in a synthetic measurement and require finding it.

Small plan (black 10 % plane at 2 and 4 m, dark and room light, first_photon,
10 000 cycles, a 40 ns window of 160 bins) so that the suite stays fast; the
full matrix over the catalogue and seeds is ``benchmarks/bench_calibrate.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from spadscan import calibrate as cal
from spadscan.cli import main
from spadscan.config import load_config, resolve_config
from spadscan.measurement import read_measurement

PLAN = """
cycles = 10000
architecture = "first_photon"
[grid]
distances_m = [2.0, 4.0]
targets = { black = 0.10 }
ambients_w_m2 = { dark = 0.0, room = 1.6 }
"""
SETS = ["--set", "tdc.window_s=40e-9", "--set", "numerics.rays=50000"]
GHOST = {"delay_s": 3e-9, "ratio": 0.3}


def _synth_files(
    d: Path, plan_text: str, injects: dict[str, list[str]], seed: int
) -> dict[str, Path]:
    """One ``synth-measurement`` file per name in ``d``, on the plan ``plan_text``."""
    plan = d / "plan.toml"
    plan.write_text(plan_text)
    out = {}
    for name, inject in injects.items():
        path = d / f"{name}.h5"
        rc = main(["synth-measurement", "--plan", str(plan), *SETS, *inject, "--seed", str(seed),
                   "--out", str(path), "-q"])  # fmt: skip
        assert rc == 0
        out[name] = path
    return out


GHOST_INJECT = {"clean": [], "ghost": ["--inject", "ghost:delay_s=3e-9,ratio=0.3"]}


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    return _synth_files(tmp_path_factory.mktemp("cal"), PLAN, GHOST_INJECT, seed=3)


def _calibrate(path: Path, workers: int = 1) -> cal.CalibrationResult:
    models = cal.build_models(read_measurement(path), seed=1)
    return cal.calibrate(
        models, max_effects=1, candidates=("ghost", "stray_light"), workers=workers
    )


@pytest.fixture(scope="module")
def ghost_result(files) -> cal.CalibrationResult:
    return _calibrate(files["ghost"])


def test_a_hidden_ghost_is_named_recovered_and_predicts_better(ghost_result) -> None:
    r = ghost_result
    assert r.named == ("ghost",)
    ghost = next(c for c in r.candidates if c.effect == "ghost")
    assert ghost.delta_ic > r.threshold and ghost.joint
    for key, truth in GHOST.items():
        # within 4 of the reported standard errors (Hesse): the tolerance is the error
        err = ghost.param_errors[key]
        assert err > 0 and abs(ghost.params[key] - truth) < 4 * err, (key, ghost.params, err)
    assert r.gain["relative_gain"] > 0
    assert r.gain["held_out_extended"] < r.gain["held_out_baseline"]


def test_calibrate_gives_the_same_numbers_in_two_worker_processes(files, ghost_result) -> None:
    """Determinism: candidates fitted whole in forked workers, Jacobians in workers."""
    r = _calibrate(files["ghost"], workers=2)
    assert r.to_dict(None) == ghost_result.to_dict(None)


def test_a_clean_file_names_nothing(files) -> None:
    r = _calibrate(files["clean"])
    assert r.named == ()
    assert all(c.delta_ic <= r.threshold for c in r.candidates)
    # the nuisances of a clean file: as believed, within their errors plus what the model
    # cannot know: calibrate traces its own responses (another seed), whose background
    # coupling differs from the data's by the trace error (~1-2 % at 50 000 rays), and
    # t_off absorbs the first-order jitter of the first edge (docs/expected.md, ~10 ps)
    n, e = r.baseline.nuisance, r.baseline.errors
    assert abs(n["s_bg"] - 1) < 4 * e["s_bg"] + 0.05 and abs(n["t_off"]) < 4 * e["t_off"] + 20e-12
    assert r.gain["relative_gain"] == 0.0


def test_cli_json_has_exactly_the_issue_keys_and_writes_a_config(files, tmp_path, capsys) -> None:
    out = tmp_path / "o"
    rc = main(["calibrate", str(files["ghost"]), "--out", str(out), "--json", "-",
               "--effects", "ghost", "--max-effects", "1", "-q"])  # fmt: skip
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"baseline", "candidates", "named_cause", "extended", "gain"}
    assert set(doc["baseline"]) == {"statistic", "dof", "p_value", "nuisance", "residual_structure"}
    assert set(doc["candidates"][0]) == {
        "effect", "params", "param_errors", "delta_statistic", "delta_ic"
    }  # fmt: skip
    assert set(doc["extended"]) == {"config_path", "params"}
    assert set(doc["gain"]) == {
        "held_out_baseline", "held_out_extended", "relative_gain", "range_bias_m"
    }  # fmt: skip
    assert set(doc["gain"]["range_bias_m"]) == {"measured", "baseline", "extended"}
    assert doc["named_cause"] == ["ghost"]
    names = {p.name for p in out.iterdir()}
    assert {"calibrated.toml", "report.md", "calibration.json", "figures"} <= names
    assert len(list((out / "figures").glob("*.png"))) == 4
    # report.md: the file's detection limits of the candidates tried (here the ghost)
    report = (out / "report.md").read_text()
    assert "What this file could have shown" in report
    assert "| ghost | delay_s=3e-09, ratio=0.05 |" in report
    # calibrated.toml is a config every command takes, and carries the ghost
    text = (out / "calibrated.toml").read_text()
    assert 'preset = "lab"' in text.splitlines()
    # its preset line replaces a default preset, and the fitted nuisances are keys
    config = resolve_config(
        load_config("automotive", [str(out / "calibrated.toml")], [], preset_is_default=True)
    )
    assert config.instrument.ghost_fraction == pytest.approx(
        doc["extended"]["params"]["ghost"]["ratio"]
    )
    nu = doc["extended"]["params"]["nuisance"]
    assert config.instrument.background_scale == pytest.approx(nu["s_bg"])
    assert config.instrument.time_offset_s == pytest.approx(nu["t_off"])
    assert config.laser.avg_power_w == pytest.approx(
        resolve_config(load_config("lab")).laser.avg_power_w * nu["s_sig"]
    )
    # predict with it: the issue's JSON
    rc = main(["predict", str(files["ghost"]), "--config", str(out / "calibrated.toml"),
               "--json", "-", "-q"])  # fmt: skip
    assert rc == 0
    pred = json.loads(capsys.readouterr().out)
    assert set(pred) == {"runs", "total"}
    assert set(pred["runs"][0]) == {
        "name", "statistic", "dof", "p_value", "peak_bin_measured", "peak_bin_predicted",
        "range_bias_m",
    }  # fmt: skip
    assert set(pred["total"]) == {"statistic", "dof", "p_value"}


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["calibrate", "{missing}", "--out", "{out}"], "missing.h5"),
        (["calibrate", "{clean}", "--out", "{out}", "--holdout", "nope"], "nope"),
        (["calibrate", "{clean}", "--out", "{out}", "--effects", "gremlins"], "gremlins"),
        (["calibrate", "{clean}", "--out", "{out}", "--threshold", "nan"], "--threshold"),
        (["calibrate", "{clean}", "--out", "{out}", "--workers", "0"], "--workers"),
        (["predict", "{missing}"], "missing.h5"),
        (["predict", "{clean}", "--config", "{missing}"], "missing.h5"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(files, tmp_path, capsys, argv, needle) -> None:
    sub = {"missing": str(tmp_path / "missing.h5"), "out": str(tmp_path / "o"),
           "clean": str(files["clean"])}  # fmt: skip
    rc = main([a.format(**sub) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "o" / "calibrated.toml").exists()


SST_PLAN = (
    'cycles = 5000\narchitecture = "sst"\n'
    '[[runs]]\nname = "b2"\ndistance_m = 2.0\nreflectivity = 0.1\n'
    '[[runs]]\nname = "b4"\ndistance_m = 4.0\nreflectivity = 0.1\n'
    "ambient_irradiance_w_m2 = 1.6\n"
)


@pytest.fixture(scope="module")
def sst_files(tmp_path_factory) -> dict[str, Path]:
    return _synth_files(tmp_path_factory.mktemp("cal_sst"), SST_PLAN, GHOST_INJECT, seed=2)


def test_sst_runs_through_with_the_chain_covariance(sst_files) -> None:
    """The paper's architecture: Gaussian statistic, goodness of fit with issue 11's
    SST chain covariance (its null p-values are uniform: docs/expected.md)."""
    models = cal.build_models(read_measurement(sst_files["clean"]), seed=1)
    r = cal.calibrate(models, max_effects=1, candidates=("ghost",))
    assert "chain covariance" in r.baseline_gof["p_value_method"]
    assert 0.0 <= r.baseline_gof["p_value"] <= 1.0 and r.baseline_gof["dof"] > 100
    assert len(r.candidates) == 1 and r.candidates[0].param_errors["ratio"] >= 0.0
    assert r.named == ()


def test_a_ghost_hidden_in_an_sst_file_is_named_and_predicts_better(sst_files) -> None:
    """SST through calibrate: the hidden ghost is named (against stray light, the
    candidate closest to it) at the threshold whose false-alarm rate the SST null
    files measure (docs/calibration.md), and the held-out runs are predicted better.
    Its values within 4 of their reported errors (``refine_sst``: the covariance at the
    fitted point; measured 2.898 +- 0.035 ns and 0.347 +- 0.014, pulls -2.9 and +3.3;
    with the believed covariance the errors were 2.2 times too small, 2.905 +- 0.014 ns,
    0.343 +- 0.008: docs/calibration.md, SST ghost)."""
    models = cal.build_models(read_measurement(sst_files["ghost"]), seed=1)
    r = cal.calibrate(models, max_effects=1, candidates=("ghost", "stray_light"))
    assert r.named == ("ghost",)
    ghost = next(c for c in r.candidates if c.effect == "ghost")
    assert ghost.delta_ic > r.threshold and ghost.joint
    for key, truth in GHOST.items():
        err = ghost.param_errors[key]
        assert err > 0 and abs(ghost.params[key] - truth) < 4 * err, (key, ghost.params, err)
    assert r.gain["relative_gain"] > 0
    assert r.gain["held_out_extended"] < r.gain["held_out_baseline"]


def test_the_fit_is_the_same_with_two_worker_processes(files) -> None:
    """Determinism: the Jacobian columns evaluated in forked workers give the same numbers."""
    from spadscan.calibrate_fit import parallel

    models = cal.build_models(read_measurement(files["ghost"]), seed=1)
    serial = cal.fit(models, [("ghost", dict(GHOST))])
    with parallel(models, 2) as ev:
        assert ev.workers == 2
        forked = cal.fit(models, [("ghost", dict(GHOST))])
    assert forked.values == serial.values and forked.errors == serial.errors
    assert forked.statistic == serial.statistic


def test_the_evaluation_shortcuts_give_the_numbers_of_full_evaluations(files) -> None:
    """The three shortcuts of calibrate's speed (docs/calibration.md, Speed, s24), each
    against the evaluation it replaces, to the last bit: a solution's histogram from the
    cache against one computed afresh (also under a phase skew, which reuses the solution
    with other TDC values); a trace scale's Jacobian column, which evaluates only that
    trace's runs, on the premise that every other run's residuals are unchanged; the
    leave-one-out's per-run statistics, each run evaluated once per distinct value of what
    it reads, against every run evaluated at every point."""
    from spadscan.calibrate_fit import _n_cells, evaluate_point

    models = cal.build_models(read_measurement(files["ghost"]), seed=1)
    m = models[0]
    nuis = {"s_sig": 1.1, "s_bg": 0.9, "t_off": 20e-12}
    skew = ("tdc_phase_skew", {f"offset_{p}_s": 3e-12 * (p % 3 - 1) for p in range(15)})
    for effects in ([], [("ghost", dict(GHOST))], [skew]):
        first = m.expected(nuis, effects)
        again = m.expected(nuis, effects)  # the cached histogram
        m.cache.clear()
        assert np.array_equal(first, again) and np.array_equal(first, m.expected(nuis, effects))
    assert not np.array_equal(m.expected(nuis, [skew]), m.expected(nuis))

    priors = cal.trace_priors(models)
    assert len(priors) >= 2
    values = {**nuis, **dict.fromkeys(priors, 1.0)}
    base, _ = evaluate_point(models, [], values)
    sizes = np.cumsum([0, *(_n_cells(m) for m in models)])
    for key in priors:
        moved, _ = evaluate_point(models, [], {**values, key: 1.02})
        for i, m in enumerate(models):
            rows = slice(sizes[i], sizes[i + 1])
            same = np.array_equal(moved[rows], base[rows])
            assert same == (m.trace_key != key), (key, m.trace_key)

    f = cal.Fit((), dict(values), dict(values), {}, 0.0, {}, 0, True, 0)
    k0, k1 = list(priors)[:2]
    changes = [{}, {"s_bg": 0.95}, {k0: 1.03}, {k0: 1.03, k1: 0.97}, {"t_off": 0.0, k1: 0.97}]
    naive = [
        np.array(cal.run_statistics(models, *cal.split_values({**values, **c}, [])))
        for c in changes
    ]
    fast = cal._per_run_stats_many(models, f, changes)
    assert all(np.array_equal(a, b) for a, b in zip(naive, fast, strict=True))


def test_least_squares_minimum_and_errors_agree_with_migrad_and_hesse(files) -> None:
    """The Gauss-Newton fit against iminuit's Migrad + Hesse on the same deviance, plus
    the trace scales' Gaussian priors written out here: same minimum (to the fits'
    tolerance, well below one unit of -2 ln L) and errors within 10 % (Hesse's numerical
    second derivatives vs (J^T J)^-1)."""
    from iminuit import Minuit

    models = cal.build_models(read_measurement(files["clean"]), seed=1)
    f = cal.fit(models)
    priors = cal.trace_priors(models)
    assert priors and all(0.005 < sg < 0.2 for sg in priors.values())
    names = ["s_sig", "s_bg", "t_off", *priors]

    def cost(x) -> float:
        nu = dict(zip(names, x, strict=True))
        nu["t_off"] *= 1e-12
        prior = sum(((nu[k] - 1.0) / sg) ** 2 for k, sg in priors.items())
        return prior + sum(cal.deviance(m, m.expected(nu)) for m in models)

    m = Minuit(cost, [1.0, 1.0, 0.0, *[1.0] * len(priors)], name=names)
    m.errordef = 1.0
    m.errors["s_sig"], m.errors["s_bg"], m.errors["t_off"] = 0.05, 0.05, 50.0
    for k, sg in priors.items():
        m.errors[k] = sg
    m.limits["s_bg"] = (0.0, 50.0)
    m.migrad()
    m.hesse()
    assert m.valid
    assert f.statistic == pytest.approx(m.fval, abs=0.05)
    for k in names:
        scale = 1e-12 if k == "t_off" else 1.0
        assert f.errors[k] == pytest.approx(m.errors[k] * scale, rel=0.1), k
        assert abs(f.values[k] - m.values[k] * scale) < 0.1 * f.errors[k], k
    # the kept covariance: its diagonal is the errors, its correlations Hesse's
    idx = [f.free.index(k) for k in names]
    cov = f.covariance[np.ix_(idx, idx)]
    sd = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(sd, [f.errors[k] for k in names], rtol=1e-9)
    corr_hesse = np.array(m.covariance.correlation())
    np.testing.assert_allclose(cov / np.outer(sd, sd), corr_hesse, atol=0.1)


def test_residuals_square_to_the_deviance(files) -> None:
    """calibrate_fit.residuals is the multinomial deviance, cell by cell, with the
    no-conversion cell: against the textbook form 2 sum [n ln(n/mu) - (n - mu)] written
    out here (``cal.deviance`` is now the residuals' sum of squares itself)."""
    import numpy as np

    from spadscan.calibrate_fit import residuals

    (m, *_) = cal.build_models(read_measurement(files["clean"]), seed=1)
    mu = m.expected({"s_sig": 1.1, "s_bg": 0.9, "t_off": 3e-11})
    r = residuals(m, mu)
    assert m.one_per_cycle and r.size == m.counts.size + 1
    n = np.append(m.counts, m.n_cycles - m.counts.sum())
    mu_all = np.append(mu, m.n_cycles - mu.sum())
    n_ln = np.where(n > 0, n * np.log(np.where(n > 0, n, 1.0) / mu_all), 0.0)
    textbook = float(2.0 * np.sum(n_ln - (n - mu_all)))
    assert float(np.sum(r**2)) == pytest.approx(textbook, rel=1e-12)
    assert cal.deviance(m, mu) == pytest.approx(textbook, rel=1e-12)


def test_phase_skew_limits_are_the_domain_of_the_runs_clock() -> None:
    """The fit's offset limits are half the runs' (smallest) clock period, 16 bins; the
    keys accept offsets at the limits (the SST's samples reordered, the converters'
    edges sorted) and refuse them at half a clock period (tdc.sst_skew_s)."""
    from types import SimpleNamespace

    from spadbase.errors import ConfigError
    from tdc import SstParams
    from tdc.registry import check_dnl

    config = resolve_config(load_config("lab"))
    for bins in ((500e-12,), (500e-12, 250e-12)):
        models = [SimpleNamespace(config=config.replace("tdc", bin_s=b, sst_clock_hz=1 / (16 * b)))
                  for b in bins]  # fmt: skip
        lo, hi = cal.effect_limits("tdc_phase_skew", models)["offset_0_s"]  # type: ignore[arg-type]
        assert hi == -lo == pytest.approx(8 * min(bins), rel=2e-6) and hi < 8 * min(bins)
    b = float(config.tdc.bin_s)
    for amp, ok in ((0.6 * b, True), (8 * b * (1 - 1e-6), True), (8 * b, False)):
        values = {f"offset_{p}_s": (amp if p % 2 == 0 else -amp) for p in range(15)}
        tdc = cal.effect_overrides("tdc_phase_skew", values, config)["tdc"]
        try:
            SstParams.from_tdc(config.replace("tdc", sst_skew_s=tuple(tdc["sst_skew_s"])).tdc)
            check_dnl(tuple(tdc["dnl_lsb"]), 160, 16)
            accepted = True
        except ConfigError:
            accepted = False
        assert accepted == ok, amp


# a white and a black plane at 2 m under 100 klux in multi_event: where the dead-time models
# differ (Asimov delta statistics of a swap ~500-800, docs/calibration.md, Dead-time swap)
PLAN_100KLUX = """
cycles = 10000
architecture = "multi_event"
[grid]
distances_m = [2.0]
targets = { white = 0.99, black = 0.10 }
ambients_w_m2 = { "100klux" = 19.62 }
"""


@pytest.fixture(scope="module")
def dead_time_files(tmp_path_factory) -> dict[str, Path]:
    injects: dict[str, list[str]] = {"clean": []} | {
        m: ["--inject", f"dead_time_model:model={m}"] for m in ("paralyzable", "nonparalyzable")
    }
    return _synth_files(tmp_path_factory.mktemp("cal_dead_time"), PLAN_100KLUX, injects, seed=3)


@pytest.mark.parametrize("model", ["paralyzable", "nonparalyzable"])
def test_either_dead_time_swap_is_named_with_its_model(dead_time_files, model) -> None:
    """The lab preset is passive; a file made with either other model names the swap and
    that model. The candidate's penalty counts what was fitted: none at the configured
    dead time (``dead_time_s`` reported without error), one with it free."""
    models = cal.build_models(read_measurement(dead_time_files[model]), seed=1)
    r = cal.calibrate(models, max_effects=1, candidates=("dead_time_model", "stray_light"))
    assert r.named == ("dead_time_model",)
    c = next(c for c in r.candidates if c.effect == "dead_time_model")
    assert c.params["model"] == model and c.joint
    n_bins = sum(int(m.run.histogram.shape[-1]) for m in models)
    assert c.delta_ic == pytest.approx(c.delta_statistic - c.n_params * math.log(n_bins))
    if c.n_params == 0:
        assert c.params["dead_time_s"] == models[0].config.spad.dead_time_s
        assert c.param_errors["dead_time_s"] is None
    else:
        # the configured 10 ns was injected: within 4 reported errors
        err = c.param_errors["dead_time_s"]
        assert err > 0 and abs(c.params["dead_time_s"] - 10e-9) < 4 * err
    assert r.gain["relative_gain"] > 0


def test_a_clean_bright_file_names_no_dead_time_swap(dead_time_files) -> None:
    models = cal.build_models(read_measurement(dead_time_files["clean"]), seed=1)
    r = cal.calibrate(models, max_effects=1, candidates=("dead_time_model", "stray_light"))
    assert r.named == ()
    assert all(c.delta_ic <= r.threshold for c in r.candidates)


def test_a_held_parameter_is_no_parameter_of_the_fit(files) -> None:
    """``held``: the dead time stays at its given value and is not among the free keys."""
    models = cal.build_models(read_measurement(files["clean"]), seed=1)
    eff = [("dead_time_model", {"model": "paralyzable", "dead_time_s": 10e-9,
                                "held": ("dead_time_s",)})]  # fmt: skip
    f = cal.fit(models, eff)
    assert set(f.free) == {*cal.NUISANCES, *cal.trace_priors(models)}
    assert f.effects[0][1]["dead_time_s"] == 10e-9
    assert cal._n_effect_params(f.effects[0]) == 0
    assert cal._n_effect_params(("dead_time_model", {"model": "paralyzable"})) == 1


def test_detection_limits_agree_with_the_refitted_asimov_value(files) -> None:
    """The first-order Asimov delta statistic of ``detection_limits`` against the baseline
    refitted on the noise-free expected histograms with the effect (Cowan et al. 2011), and
    the structural zero: first_photon runs cannot show a dead-time swap (one conversion a
    cycle, the SPAD recharged long before the next; docs/calibration.md)."""
    import dataclasses

    models = cal.build_models(read_measurement(files["clean"]), seed=1)
    base = cal.fit(models)
    lims = {(d["effect"], d["params"].get("model")): d for d in cal.detection_limits(models, base)}
    dead = [d for (e, _), d in lims.items() if e == "dead_time_model"]
    assert len(dead) == 2 and all(d["asimov_delta_statistic"] < 0.5 for d in dead)
    assert all(d["median_named"] is False and d["needed"] == 10.0 for d in dead)
    ghost = lims[("ghost", None)]
    saved = [m.run for m in models]
    refits = []
    try:
        for effects in ([], [("ghost", ghost["params"])]):
            for m in models:
                m.run = dataclasses.replace(m.run, histogram=m.expected(base.nuisance, effects))
            refits.append(cal.fit(models, start=base.values).statistic)
    finally:
        for m, run in zip(models, saved, strict=True):
            m.run = run
            m.cache.clear()
    # the baseline refitted on the Asimov data, less its refit without the effect (the
    # trace scales' priors only)
    refit = refits[1] - refits[0]
    assert ghost["asimov_delta_statistic"] == pytest.approx(refit, rel=0.03)
    assert ghost["median_named"] == (refit > ghost["needed"])


def test_a_negative_start_warns_nothing(files) -> None:
    """The fit's coordinates of a parameter not fitted in its logarithm are not logs: a
    negative start (t_off < 0, as every joint refit after a baseline with t_off < 0) used
    to print 'spadscan: warning: invalid value encountered in log'."""
    import warnings

    models = cal.build_models(read_measurement(files["clean"]), seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = cal.fit(models, start={"t_off": -20e-12}, fix=("s_sig", "s_bg"))
    assert "t_off" in f.free and "s_sig" not in f.free


def test_refine_sst_keeps_the_fit_where_the_covariance_is_not_positive_definite() -> None:
    """Where the chain covariance at the fitted point has no Cholesky factor with the
    jitter term nor without it (docs/calibration.md, Phase skew range), refine_sst
    returns the fit on the believed covariance instead of stopping the calibration."""
    import dataclasses
    from types import SimpleNamespace
    from typing import Any

    import numpy as np

    @dataclasses.dataclass
    class _Sst:
        run: Any
        sst_whitener: Any = dataclasses.field(default_factory=lambda: np.eye(1))

        def prepare_sst(self, nuisance: Any, effects: Any, *, jitter: bool = True) -> None:
            raise np.linalg.LinAlgError("Matrix is not positive definite")

    f = SimpleNamespace(effects=(("tdc_phase_skew", {}),), nuisance={})
    assert cal.refine_sst([_Sst(SimpleNamespace(architecture="sst"))], f) is f  # type: ignore[arg-type, list-item]
