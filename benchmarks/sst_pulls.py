"""Issue 12: the pulls of an effect named on ``--plan sst`` files, taken apart.

For one hidden effect at ``bench_calibrate.py``'s draw of seed ``--seed`` (or the fixed
values of ``--params``) on the SST plan, the fitted values and their reported errors
on data whose truth is known (``--modes``, comma-separated):

- ``file``: the synthetic file itself (``synth-measurement``, its own traces, seed
  100 + seed), calibrated on ``build_models(seed=seed)``: the calibrate path (baseline,
  screen, joint, ``refine_sst``), and a joint fit started at the truth;
- ``asimov``: the data's *expected* histograms (on the data's own trace, re-traced
  from the run's recorded seed, at the truth: nuisances 1, 1, 0) fitted on the
  calibration's trace: the bias from the two traces alone, without noise; ``asimov-own``
  the same on the calibration's own trace (the fit's own bias: 0 if it converges);
  ``asimov-fine`` the expected histograms on the calibration's trace with the chain at
  ``1 / --fine-div`` of its step (default 4): the bias of the chain's discretisation
  (``t_off``: the SST timing, docs/calibration.md, SST timing);
- ``replicas``: ``--replicas`` Monte-Carlo histograms of every run on the
  calibration's own trace at the truth (no trace error), each fitted (joint from the
  truth, then ``refine_sst``): the scatter of the fitted values against their errors,
  and their mean against the truth (the forward model's bias, within the replicas'
  standard error); each run from its own stream (``synth.run_seed``);
  ``replicas-data`` the same with the model and the replicas on the data's own trace
  (replica 0 is the file's own histogram);
- ``directions``: the covariance at the truth along each parameter's whitened
  derivative, on replicas (:func:`directions`);
- ``linear``: the fit linearised at the truth, its scatter over its errors on
  replicas, and the file's own linearised pulls (:func:`linear`; ``--fits N`` also
  fits the first N replicas); ``linear-data`` on the data's own trace,
  ``linear-fileseeds`` that with the noise streams of ``synth-measurement``'s files
  0, 1, ... (``run_seed(j, run)``).

``--synth-seed`` / ``--trace-seed`` set the file's seed and the calibration's trace
seed (default 100 + seed and seed, as ``bench_calibrate.py``).

Prints one JSON line per fit and a summary per mode: for every parameter the mean
of (fitted - truth), its standard error, the scatter, the mean reported error and
pulls, for the plain (believed covariance) and the refined fit.

    PYTHONPATH=. python benchmarks/sst_pulls.py --effect tdc_phase_skew --seed 0 \\
        --modes file,asimov,replicas --replicas 10 [--cycles 10000]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _quantities(effect: str, values: dict[str, Any], errors: dict[str, Any]) -> dict[str, Any]:
    """The reported parameters and errors, the skew's as sigma_s (and its offsets' rms error)."""
    if effect == "tdc_phase_skew":
        return {"sigma_s": (values["sigma_s"], errors["sigma_s"])}
    return {k: (values[k], errors[k]) for k in values if isinstance(values[k], float)}


def _report(effect: str, f: Any, idx: int) -> dict[str, Any]:
    from spadscan import calibrate as cal

    v, e = cal._report_params(effect, f, idx)
    out = {k: {"value": a, "error": b} for k, (a, b) in _quantities(effect, v, e).items()}
    # the shared time offset (truth 0): its bias is the SST model's timing against the data
    out["t_off"] = {"value": float(f.nuisance["t_off"]), "error": float(f.errors.get("t_off", 0))}
    if effect == "tdc_phase_skew":
        out["offsets_s"] = {"value": v["offsets_s"], "error": e["offsets_s"]}
    return out


def _truth_start(effect: str, params: dict[str, Any]) -> dict[str, Any]:
    if effect == "tdc_phase_skew":
        off = params["offsets_s"]
        return {f"offset_{p}_s": float(off[p]) for p in range(len(off) - 1)}
    return {k: float(v) for k, v in params.items()}


def fits(models: list[Any], effect: str, params: dict[str, Any], path: bool) -> dict[str, Any]:
    """The calibrate path (``path``) and the joint fit from the truth, each refined."""
    from spadscan import calibrate as cal

    out: dict[str, Any] = {}
    c0 = time.process_time()
    if path:
        base = cal.fit(models)
        st = cal.residual_structure(models, base)
        c = cal.fit_candidate(effect, models, base, st)
        j = cal.refit_joint(c, models, base)
        r = cal.refine_sst(models, j.fit)
        out["path_plain"] = _report(effect, j.fit, 0)
        out["path_refined"] = _report(effect, r, 0)
        out["path_statistic"] = [j.fit.statistic, r.statistic]
        out["path_calls"] = [j.fit.calls, r.calls]
    truth = {"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0}
    eff = [(effect, _truth_start(effect, params))]
    f = cal.fit(models, eff, start=truth)
    r = cal.refine_sst(models, f)
    # which runs' covariance at the fit is not positive definite with the jitter term
    # (refine_sst then takes the one without it)
    out["indefinite_with_jitter"] = []
    for m in models:
        if m.run.architecture == "sst":
            try:
                dataclasses.replace(m).prepare_sst(f.nuisance, f.effects)
            except np.linalg.LinAlgError:
                out["indefinite_with_jitter"].append(m.run.name)
    out["truth_plain"] = _report(effect, f, 0)
    out["truth_refined"] = _report(effect, r, 0)
    out["truth_statistic"] = f.statistic
    out["truth_per_run"] = {k: round(v, 2) for k, v in f.per_run.items()}
    out["refined"] = r is not f
    out["nuisance"] = {k: round(v, 6) for k, v in r.nuisance.items()}
    out["cpu_s"] = round(time.process_time() - c0, 1)
    return out


def _truth_overrides(effect: str, params: dict[str, Any], config: Any) -> Any:
    from spadscan import calibrate as cal

    vals = dict(params)
    return cal._apply(config, cal.effect_overrides(effect, vals, config))


def directions(models: list[Any], effect: str, params: dict[str, Any], k: int, base: int) -> None:
    """``--modes directions``: the covariance at the truth along the effect's directions.

    Per SST run, whitened with the covariance at the truth (``prepare_sst`` with the
    effect, the calibration's own trace), ``k`` Monte-Carlo replicas' residuals ``r`` at
    the true mean; for each parameter the unit direction ``u`` of its whitened
    derivative: ``mean (u . r)^2`` is 1 where the covariance is right along it (an
    error that comes out too small shows as > 1), ``mean |r|^2 / cells`` the whole.
    """
    from spadscan import calibrate as cal
    from spadscan.calibrate_fit import residuals
    from spadscan.histogram import run_histogram
    from spadscan.synth import run_seed

    nuis = dict(cal._NUISANCE_START)
    eff = [(effect, _truth_start(effect, params))]
    keys = list(eff[0][1])
    for m in models:
        if m.run.architecture != "sst":
            continue
        c = dataclasses.replace(m)
        c.prepare_sst(nuis, eff)
        mu = c.expected(nuis, eff)
        cols = {}
        for key in keys:
            h = 1e-3 * max(abs(float(eff[0][1][key])), 1e-12)
            v = dict(eff[0][1])
            v[key] = float(v[key]) + h
            c.run = dataclasses.replace(c.run, histogram=mu)
            cols[key] = -residuals(c, c.expected(nuis, [(effect, v)])) / h
        cfg = _truth_overrides(effect, params, m.config)
        rs = []
        for j in range(k):
            hist = run_histogram(cfg, architecture="sst", n_cycles=m.n_cycles,
                                 seed=run_seed(base + 1000 + j, m.run.name),
                                 response=m.response)  # fmt: skip
            c.run = dataclasses.replace(
                c.run, histogram=np.asarray(hist.histograms["sst"].counts[m.macro], dtype=float)
            )
            c.expected(nuis, eff)
            rs.append(residuals(c, mu))
        r = np.asarray(rs)
        chi2 = float(np.mean(np.sum(r**2, axis=1))) / r.shape[1]
        out = {"run": m.run.name, "replicas": k, "cells": int(r.shape[1]),
               "chi2_per_cell": round(chi2, 4)}  # fmt: skip
        for key, g in cols.items():
            u = g / np.linalg.norm(g)
            p = r @ u
            out[f"var_along.{key}"] = round(float(np.mean(p**2)), 3)
            out[f"se.{key}"] = round(float(np.std(p**2, ddof=1) / np.sqrt(k)), 3)
        print(json.dumps(out), flush=True)


def linear(
    models: list[Any], effect: str, params: dict[str, Any], k: int, base: int, n_fits: int = 0
) -> None:
    """``--modes linear``: the fit linearised at the truth, on ``k`` replicas.

    Every SST run whitened with the covariance at the truth (the calibration's own
    trace), the Jacobian ``J`` of all the fit's residuals (every run, the trace priors)
    in all its free parameters (nuisances, trace scales, the effect's) by forward
    differences; each replica's linearised estimate ``-(J^T J)^-1 J^T r``. Prints per
    parameter the scatter of those estimates over the error ``sqrt((J^T J)^-1)``: 1 where
    the covariance is right for that parameter (its correlations with the nuisances
    included), before any non-linearity of the fit.
    """
    from spadscan import calibrate as cal
    from spadscan.calibrate_fit import evaluate_point
    from spadscan.histogram import run_histogram
    from spadscan.synth import run_seed

    copies = [dataclasses.replace(m) for m in models]
    own = [c.run for c in copies]  # the file's histograms
    nuis = dict(cal._NUISANCE_START)
    eff = [(effect, _truth_start(effect, params))]
    for c in copies:
        c.prepare_sst(nuis, eff)
    values = dict(nuis)
    values.update(dict.fromkeys(cal.trace_priors(copies), 1.0))
    values.update({f"0.{effect}.{p}": float(v) for p, v in eff[0][1].items()})
    for c in copies:  # the data at the truth's mean: r = 0 there
        c.run = dataclasses.replace(c.run, histogram=c.expected(nuis, eff))
    r0, _ = evaluate_point(copies, eff, values)
    keys = list(values)
    cols = []
    for key in keys:
        h = 1e-12 if key == "t_off" else 1e-4 * max(abs(values[key]), 1e-9)
        v = dict(values)
        v[key] += h
        cols.append((evaluate_point(copies, eff, v)[0] - r0) / h)
    jac = np.stack(cols, axis=1)
    cov = np.linalg.inv(jac.T @ jac)
    err = np.sqrt(np.diag(cov))
    for c, run in zip(copies, own, strict=True):
        c.run = run
    r, _ = evaluate_point(copies, eff, values)
    lin = -cov @ (jac.T @ r)
    pulls = {key: round(float(lin[i] / err[i]), 3) for i, key in enumerate(keys)}
    print(json.dumps({"file_linear_pulls": pulls}), flush=True)
    est = []
    for j in range(k):
        for c, m in zip(copies, models, strict=True):
            cfg = _truth_overrides(effect, params, m.config)
            hist = run_histogram(cfg, architecture=m.run.architecture, n_cycles=m.n_cycles,
                                 seed=run_seed(base + 2000 + j if base >= 0 else j, m.run.name),
                                 response=m.response)  # fmt: skip
            c.run = dataclasses.replace(
                c.run,
                histogram=np.asarray(hist.histograms[m.run.architecture].counts[m.macro], float),
            )
        r, _ = evaluate_point(copies, eff, values)
        est.append(-cov @ (jac.T @ r))
        if j < n_fits:  # the fit itself on the same replica (models' believed whitening)
            for c, m in zip(copies, models, strict=True):
                m.run = c.run
            row = fits(models, effect, params, path=False)
            lin = {key: float(est[-1][i] / err[i]) for i, key in enumerate(keys) if "." in key
                   and not key.startswith(cal.TRACE_SCALE)}  # fmt: skip
            print(json.dumps({"replica": j, "linear_pulls": lin, "fit": row}), flush=True)
    e = np.asarray(est)
    out: dict[str, Any] = {"replicas": k, "load_1min": os.getloadavg()[0]}
    if effect == "tdc_phase_skew":  # sigma_s, linearised: its gradient in the 15 offsets
        idx = [i for i, key in enumerate(keys) if ".offset_" in key]
        x = np.array([values[keys[i]] for i in idx])
        _, sig, _, e_sig = cal.skew_errors(x, cov[np.ix_(idx, idx)])
        off = np.append(x, -x.sum())
        g = (off[:-1] - off[-1]) / (off.size * sig)
        d_sig = e[:, idx] @ g
        out["sigma_s"] = {
            "error": e_sig,
            "scatter_over_error": round(float(d_sig.std(ddof=1) / e_sig), 3),
            "mean_over_error": round(float(d_sig.mean() / e_sig), 3),
        }
    for i, key in enumerate(keys):
        out[key] = {
            "error": float(err[i]),
            "scatter_over_error": round(float(e[:, i].std(ddof=1) / err[i]), 3),
            "mean_over_error": round(float(e[:, i].mean() / err[i]), 3),
        }
    print(json.dumps({"linear": out}), flush=True)


def _on_data_trace(models: list[Any]) -> None:
    """The models re-made on the data's own traces (re-traced from each run's recorded
    seed), without the data's trace error (``synth_power*``: the traces are the same)."""
    from spadscan import calibrate as cal
    from spadscan.histogram import STAGES, trace_plane_response

    for m in models:
        ss = np.random.SeedSequence(int(m.run.attrs["synth_seed"])).spawn(len(STAGES))
        m.response = trace_plane_response(m.config, rng=np.random.default_rng(ss[0]))
        m.cache.clear()
        attrs = {k: v for k, v in m.run.attrs.items() if not k.startswith("synth_power")}
        m.run = dataclasses.replace(m.run, attrs=attrs)
        m.trace_sigma = cal.trace_sigma(m.run, m.response, m.macro)
        m.prepare_sst()


def summarise(rows: list[dict[str, Any]], truth: dict[str, float]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for kind in ("path_plain", "path_refined", "truth_plain", "truth_refined"):
        for k, t in {**truth, "t_off": 0.0}.items():
            vals = [r[kind][k]["value"] for r in rows if kind in r and k in r[kind]]
            errs = [r[kind][k]["error"] for r in rows if kind in r and k in r[kind]]
            if not vals:
                continue
            d = np.asarray(vals) - t
            e = np.asarray(errs, dtype=float)
            pulls = d / e
            out[f"{kind}.{k}"] = {
                "n": len(d),
                "mean_diff": float(d.mean()),
                "se_mean": float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else None,
                "scatter": float(d.std(ddof=1)) if d.size > 1 else None,
                "mean_error": float(e.mean()),
                "scatter_over_error": float(d.std(ddof=1) / e.mean()) if d.size > 1 else None,
                "pull_mean": float(pulls.mean()),
                "pull_rms": float(np.sqrt(np.mean(pulls**2))),
            }
    return out


def main() -> int:
    import bench_calibrate as bc

    from spadscan import calibrate as cal
    from spadscan.cli import main as cli
    from spadscan.histogram import STAGES, run_histogram, trace_plane_response
    from spadscan.measurement import read_measurement
    from spadscan.synth import run_seed

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--effect", default="tdc_phase_skew")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--params", default=None, help="JSON: the effect's values [the draw]")
    ap.add_argument("--plan", default=None, help="a plan TOML [bench_calibrate's sst]")
    ap.add_argument("--cycles", type=int, default=None, help="cycles a run [the plan's]")
    ap.add_argument("--modes", default="file,asimov,replicas")
    ap.add_argument("--replicas", type=int, default=8)
    ap.add_argument("--fits", type=int, default=0, help="linear mode: also fit this many")
    ap.add_argument("--fine-div", type=float, default=4.0, help="asimov-fine: chain step / [4]")
    ap.add_argument("--no-path", action="store_true", help="file mode: only the fit from truth")
    ap.add_argument("--file", default=None, help="write / reuse the synthetic file here")
    ap.add_argument("--synth-seed", type=int, default=None, help="[100 + seed]")
    ap.add_argument("--trace-seed", type=int, default=None, help="build_models' [seed]")
    args = ap.parse_args()
    modes = args.modes.split(",")
    synth_seed = 100 + args.seed if args.synth_seed is None else args.synth_seed
    trace_seed = args.seed if args.trace_seed is None else args.trace_seed
    effect = args.effect
    rng = np.random.default_rng([args.seed, zlib.crc32(effect.encode())])
    params = json.loads(args.params) if args.params else bc.draw(effect, rng)
    truth = (
        {"sigma_s": float(np.sqrt(np.mean(np.square(params["offsets_s"]))))}
        if effect == "tdc_phase_skew"
        else {k: float(v) for k, v in params.items()}
    )
    plan_text = Path(args.plan).read_text() if args.plan else bc.PLAN_SST
    if args.cycles:
        plan_text = plan_text.replace("cycles = 10000", f"cycles = {args.cycles}")
    print(json.dumps({"effect": effect, "seed": args.seed, "truth": truth,
                      "load_1min": os.getloadavg()[0]}), flush=True)  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        plan = Path(d) / "plan.toml"
        plan.write_text(plan_text)
        path = Path(args.file) if args.file else Path(d) / "f.h5"
        if not path.exists():
            given = {k: v for k, v in params.items() if k != "sigma_s" or "offsets_s" not in params}
            inject = effect + ":" + ",".join(f"{k}={bc._inject_value(v)}" for k, v in given.items())
            rc = cli(["synth-measurement", "--plan", str(plan), *bc.SETS, "--inject", inject,
                      "--seed", str(synth_seed), "--out", str(path), "-q"])  # fmt: skip
            if rc != 0:
                return rc
        meas = read_measurement(path)
        models = cal.build_models(meas, seed=trace_seed)
        results: dict[str, list[dict[str, Any]]] = {}
        if "file" in modes:
            row = fits(models, effect, params, path=not args.no_path)
            print(json.dumps({"mode": "file", **row}), flush=True)
            results["file"] = [row]
        for mode in ("asimov", "asimov-own"):
            if mode not in modes:
                continue
            for m in models:
                cfg = _truth_overrides(effect, params, m.config)
                response = m.response
                if mode == "asimov":  # the data's own trace, from the run's recorded seed
                    ss = np.random.SeedSequence(int(m.run.attrs["synth_seed"])).spawn(len(STAGES))
                    response = trace_plane_response(m.config, rng=np.random.default_rng(ss[0]))
                dm = dataclasses.replace(m, config=cfg, response=response, cache={})
                mu = dm.expected(dict(cal._NUISANCE_START), ())
                m.run = dataclasses.replace(m.run, histogram=mu)
            row = fits(models, effect, params, path=False)
            print(json.dumps({"mode": mode, **row}), flush=True)
            results[mode] = [row]
        if "asimov-fine" in modes:  # the chain at a finer step: its discretisation's bias
            import expected.macro_pixel as mp

            solve = mp.solve_macro_pixel

            def finer(*a: Any, max_step_s: float = 250e-12, **k: Any) -> Any:
                return solve(*a, max_step_s=max_step_s / args.fine_div, **k)

            mp.solve_macro_pixel = finer
            try:
                mus = [
                    dataclasses.replace(m, config=_truth_overrides(effect, params, m.config),
                                        cache={}).expected(dict(cal._NUISANCE_START), ())
                    for m in models
                ]  # fmt: skip
            finally:
                mp.solve_macro_pixel = solve
            for m, mu in zip(models, mus, strict=True):
                m.run = dataclasses.replace(m.run, histogram=mu)
            row = fits(models, effect, params, path=False)
            print(json.dumps({"mode": "asimov-fine", "fine_div": args.fine_div, **row}), flush=True)
            results["asimov-fine"] = [row]
        for mode in ("replicas", "replicas-data"):
            if mode not in modes:
                continue
            if mode == "replicas-data":  # the model on the data's own trace
                _on_data_trace(models)
            rows = []
            for k in range(args.replicas):
                for m in models:
                    cfg = _truth_overrides(effect, params, m.config)
                    # each run its own stream, as synth-measurement's (run_seed): one seed for
                    # all runs would draw their noise from the same numbers
                    s = run_seed(50000 + 97 * args.seed + k, m.run.name)
                    if mode == "replicas-data" and k == 0:  # the file's own histogram
                        s = int(m.run.attrs["synth_seed"])
                    h = run_histogram(cfg, architecture=m.run.architecture,
                                      n_cycles=m.n_cycles, seed=s, response=m.response)  # fmt: skip
                    counts = np.asarray(h.histograms[m.run.architecture].counts[m.macro])
                    m.run = dataclasses.replace(m.run, histogram=counts.astype(np.int64))
                row = fits(models, effect, params, path=False)
                print(json.dumps({"mode": mode, "k": k, **row}), flush=True)
                rows.append(row)
            results[mode] = rows
        if "linear-data" in modes:
            _on_data_trace(models)
            linear(models, effect, params, args.replicas, 50000 + 97 * args.seed, args.fits)
        if "linear-fileseeds" in modes:  # replicas j: synth-measurement's seeds of file j
            _on_data_trace(models)
            linear(models, effect, params, args.replicas, -1, args.fits)
        if "linear" in modes:
            linear(models, effect, params, args.replicas, 50000 + 97 * args.seed, args.fits)
        if "directions" in modes:
            directions(models, effect, params, args.replicas, 50000 + 97 * args.seed)
    for mode, rows in results.items():
        print(json.dumps({"summary": mode, "load_1min": os.getloadavg()[0],
                          **summarise(rows, truth)}), flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
