"""Goodness of fit on null data: are the p-values of the noise model uniform?

For each case, ``--seeds`` independent Monte-Carlo histograms of ``--cycles`` cycles
(lab timing, 4 x 4 macro-pixel lit unevenly, 4 ns return at 20 ns, 150 ps
jitter, 4-bit SST) are tested against their expected histogram with the covariance
of ``expected.noise``: first_photon multinomial; SST on the differenced histogram
with ``sst_difference_covariance`` (``method="chain"``: the chain's two-time joint
probabilities, and, for reference, the older ``method="pulses"``; with crosstalk also
``crosstalk="avalanche"``, the s20 pairing of every avalanche); multi_event
(Poisson) and coincidence (one conversion per cycle: multinomial) with the models of
``architecture_gof``. Cases: dark, room
light, 10 klux and 100 klux; the three dead-time models; a saturating return
(50 photons: all 16 SPADs high is likely); afterpulsing; Table II crosstalk (SPADs
not independent: approximate; and a bright passive return with it). Prints, per case
and statistic, the mean chi2/dof (null: 1 +- sqrt(2/(dof seeds))), the
Kolmogorov-Smirnov p-value of the p-values against the uniform distribution, and the
CPU time of the covariance (JSON lines).

    PYTHONPATH=. python benchmarks/null_pvalues.py [--seeds 40] [--cycles 2000] [--cases a,b]

Two modes on measurement files (issue 12, the calibration's SST p-value taken apart):

- ``--replicas-of FILE.h5 [--seeds K]``: every SST run of the file simulated K times on
  the calibration's own trace (``calibrate.build_models(seed=0)``, ``run_histogram`` with
  its response) at the believed config, whitened with the chain covariance of the
  differenced histogram (bins merged to >= 25 variance) with each crosstalk pairing
  (``edge``, ``avalanche``, none); per run the mean chi2/dof (null 1, its standard
  error from the replicas), the covariance's share (trace of the whitened replicas'
  covariance / dof) and the trace term's chi2 units ``tr(C_trace (C + C_trace)^-1)``.
- ``--fit-files A.h5 B.h5 ...``: the baseline fit (``calibrate.fit`` with the trace
  scales, ``build_models(seed=k)`` for the k-th file as ``bench_calibrate.py`` does) and
  ``gof`` per file: per run chi2 and dof, and without the traced shares' covariance;
  the trace scales' prior terms; the total's chi2 - dof.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np

CASES = {
    "nonpar_10klux_5": ("nonparalyzable", 1.8e6, 5.0, {}),
    "passive_10klux_5": ("passive", 1.8e6, 5.0, {}),
    "passive_room_0.5": ("passive", 1e5, 0.5, {}),
    "paralyzable_dark_5": ("paralyzable", 0.0, 5.0, {}),
    "passive_100klux_5": ("passive", 1.8e7, 5.0, {}),
    "nonpar_100klux_0.5": ("nonparalyzable", 1.8e7, 0.5, {}),
    "paralyzable_100klux_5": ("paralyzable", 1.8e7, 5.0, {}),
    "passive_dark_50_saturating": ("passive", 0.0, 50.0, {}),
    "passive_10klux_5_afterpulse": ("passive", 1.8e6, 5.0, {"afterpulse_prob": 0.02}),
    "passive_10klux_5_tableII_xt": (
        "passive",
        1.8e6,
        5.0,
        {
            "afterpulse_prob": 0.002,
            "crosstalk_h": 0.03021,
            "crosstalk_v": 0.01087,
            "crosstalk_d": 0.00725,
        },
    ),  # fmt: skip
    # a bright passive return with Table II crosstalk (the lab's white 99 % at 2 m): most
    # SPADs re-trigger while high, so avalanches and rising edges differ (issue 12)
    "passive_dark_40": ("passive", 0.0, 40.0, {"afterpulse_prob": 0.002}),
    "passive_dark_40_tableII_xt": (
        "passive",
        0.0,
        40.0,
        {
            "afterpulse_prob": 0.002,
            "crosstalk_h": 0.03021,
            "crosstalk_v": 0.01087,
            "crosstalk_d": 0.00725,
        },
    ),  # fmt: skip
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--replicas-of", default=None, metavar="FILE.h5")
    ap.add_argument("--fit-files", nargs="+", default=None, metavar="FILE.h5")
    ap.add_argument(
        "--variants",
        default="",
        help="SST covariance variants, comma-separated: no_jitter (term 1 without its jitter "
        "shift, the model of the un-jittered outputs), xt_none (no crosstalk pairs), "
        "xt_edge (the pairs of rising edges counted as two new pulses, s21-s23), "
        "half_step (mean and covariance on a chain of half the bin), cascades (mean and "
        "covariance with calibrate's SST_CROSSTALK_ITERATIONS crosstalk generations, the "
        "default crosstalk response; s23's took the edge pairs), "
        "cascades_xt_none (those without the crosstalk pairs) []",
    )
    ap.add_argument("--sst-only", action="store_true", help="the SST statistics only")
    args = ap.parse_args()
    if args.replicas_of:
        replicas_of(args.replicas_of, args.seeds)
        return
    if args.fit_files:
        fit_files(args.fit_files)
        return
    from scipy import stats

    import detector
    import tdc as tdc_mod
    from detector.params import SpadParams
    from expected.architectures import (
        BinGrid,
        expected_coincidence,
        expected_first_photon,
        expected_multi_event,
        expected_sst,
    )
    from expected.macro_pixel import solve_macro_pixel
    from expected.noise import (
        architecture_gof,
        chi2_test,
        multinomial_covariance,
        sst_difference,
        sst_difference_covariance,
    )
    from expected.validation import gaussian_flux
    from raycast.sensor import SensorLayout
    from tdc.params import TdcParams

    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)
    tdc = TdcParams(bin_s=250e-12, window_s=80e-9, sst_bits=4)
    grid = BinGrid.from_tdc(tdc)
    n = args.cycles
    print(json.dumps({"load_avg_1min": os.getloadavg()[0]}), flush=True)
    for label in args.cases.split(","):
        model, bg, mu, extra = CASES[label]
        spad = SpadParams(**{
            "pdp": 0.05, "fill_factor": 0.605, "pitch_m": 15e-6, "dead_time_s": 10e-9,
            "dead_time_model": model, "pulse_width_s": 0.0, "dcr_cps": 65.0,
            "afterpulse_prob": 0.0, "afterpulse_tau_s": 20e-9, "crosstalk_h": 0.0,
            "crosstalk_v": 0.0, "crosstalk_d": 0.0, "jitter_fwhm_s": 150e-12, **extra,
        })  # fmt: skip
        flux = gaussian_flux(layout, spad, period_s=1 / 12e6, signal_photons=mu, delay_s=20e-9,
                             background_cps=bg, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
        sol = solve_macro_pixel(flux, spad)
        fp = expected_first_photon(sol, tdc, grid)
        fp_cov = multinomial_covariance(fp, n)
        sst_d = sst_difference(n * expected_sst(sol, tdc, grid))
        c0 = time.process_time()
        cov_chain = sst_difference_covariance(sol, tdc, grid, n)
        cpu_cov = time.process_time() - c0
        cov_pulses = sst_difference_covariance(sol, tdc, grid, n, method="pulses")
        # with crosstalk, also the s20 pairing (every avalanche, not only rising edges)
        has_xt = any(float(extra.get(k, 0.0)) > 0 for k in ("crosstalk_h", "crosstalk_v",
                                                              "crosstalk_d"))  # fmt: skip
        cov_aval = (sst_difference_covariance(sol, tdc, grid, n, crosstalk="avalanche")
                    if has_xt else None)  # fmt: skip
        others = {} if args.sst_only else {
            "multi_event": expected_multi_event(sol, tdc, grid),
            "coincidence": expected_coincidence(sol, tdc, grid),
        }  # fmt: skip
        res: dict[str, list] = {"sst_chain": [], "sst_pulses": [], **{k: [] for k in others}}
        if not args.sst_only:
            res["first_photon"] = []
        if cov_aval is not None:
            res["sst_chain_xt_avalanche"] = []
        variants: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # name: (mean D, covariance)
        for v in filter(None, args.variants.split(",")):
            if v == "no_jitter":
                flat = dataclasses.replace(spad, jitter_fwhm_s=0.0)
                variants[v] = (sst_d, sst_difference_covariance(sol, tdc, grid, n, spad=flat))
            elif v == "xt_edge":  # the s21-s23 pairing: rising edges as two new pulses
                variants[v] = (sst_d, sst_difference_covariance(sol, tdc, grid, n,
                                                                crosstalk="edge"))  # fmt: skip
            elif v == "xt_none":
                variants[v] = (sst_d, sst_difference_covariance(sol, tdc, grid, n,
                                                                crosstalk="none"))  # fmt: skip
            elif v in ("cascades", "cascades_xt_none"):  # calibrate's SST solution
                from spadscan.calibrate import SST_CROSSTALK_ITERATIONS as K

                sol3 = solve_macro_pixel(flux, spad, crosstalk_iterations=K)
                xt = "none" if v == "cascades_xt_none" else "response"
                cov3 = sst_difference_covariance(sol3, tdc, grid, n, crosstalk=xt)
                variants[v] = (sst_difference(n * expected_sst(sol3, tdc, grid)), cov3)
            elif v == "half_step":
                sol2 = solve_macro_pixel(flux, spad, max_step_s=grid.bin_s / 2)
                variants[v] = (sst_difference(n * expected_sst(sol2, tdc, grid)),
                               sst_difference_covariance(sol2, tdc, grid, n))  # fmt: skip
            else:
                raise SystemExit(f"null_pvalues: --variants {v!r} is unknown")
            res[f"sst_chain_{v}"] = []
        for child in np.random.SeedSequence(99).spawn(args.seeds):
            ev = detector.simulate(flux, spad, n_cycles=n, rng=np.random.default_rng(child),
                                   threads=1)  # fmt: skip
            archs = ["sst", *others] if args.sst_only else ["first_photon", "sst", *others]
            h = tdc_mod.run_architectures(ev, tdc, archs)
            if not args.sst_only:
                res["first_photon"].append(chi2_test(h["first_photon"].counts[0], n * fp, fp_cov))
            d = sst_difference(h["sst"].counts[0])
            res["sst_chain"].append(chi2_test(d, sst_d, cov_chain))
            res["sst_pulses"].append(chi2_test(d, sst_d, cov_pulses))
            if cov_aval is not None:
                res["sst_chain_xt_avalanche"].append(chi2_test(d, sst_d, cov_aval))
            for v, (mean_v, cov_v) in variants.items():
                res[f"sst_chain_{v}"].append(chi2_test(d, mean_v, cov_v))
            for name, mu_o in others.items():  # architecture_gof's own noise model
                res[name].append(architecture_gof(name, h[name].counts[0], mu_o, n, sol, tdc,
                                                  grid))  # fmt: skip
        for name, rs in res.items():
            p = [r.p_value for r in rs]
            chi = np.array([r.chi2 / r.dof for r in rs])
            below = float(np.mean(np.asarray(p) < 0.05))
            out = {
                "case": label, "statistic": name, "dof": rs[0].dof,
                "mean_chi2_dof": round(float(chi.mean()), 4),
                "se_chi2_dof": round(float(chi.std(ddof=1) / np.sqrt(chi.size)), 4),
                "ks_p": float(f"{stats.kstest(p, 'uniform').pvalue:.3g}"), "seeds": args.seeds,
                # a calibrated p-value: 0.05 +- sqrt(0.05 x 0.95 / seeds) below 0.05
                "frac_p_below_0.05": round(below, 4),
                "binomial_se": round(float(np.sqrt(0.05 * 0.95 / len(p))), 4),
            }  # fmt: skip
            if name == "sst_chain":
                out["cov_cpu_s"] = round(cpu_cov, 2)
            print(json.dumps(out), flush=True)


def replicas_of(path: str, n_replicas: int) -> None:
    """The ``--replicas-of`` mode (module notes)."""
    from expected.noise import merge_matrix, sst_difference, sst_difference_covariance
    from spadscan import calibrate as cal
    from spadscan.histogram import run_histogram
    from spadscan.measurement import read_measurement

    print(json.dumps({"load_avg_1min": os.getloadavg()[0]}), flush=True)
    for m in cal.build_models(read_measurement(path), seed=0):
        if m.run.architecture != "sst":
            continue
        mu = m.expected(dict(cal._NUISANCE_START), ())
        sol, tdc = m.cache["last_sol"]
        grid = cal._grid(m)
        c0 = time.process_time()
        covs = {x: sst_difference_covariance(sol, tdc, grid, m.n_cycles, crosstalk=x)
                for x in ("edge", "avalanche", "none")}  # fmt: skip
        cpu_cov = (time.process_time() - c0) / 3
        a = merge_matrix(np.diag(covs["edge"]), 25.0)
        r = np.empty((n_replicas, a.shape[0]))
        for k in range(n_replicas):
            h = run_histogram(m.config, architecture="sst", n_cycles=m.n_cycles,
                              seed=20000 + k, response=m.response)  # fmt: skip
            counts = np.asarray(h.histograms["sst"].counts[m.macro], dtype=np.float64)
            r[k] = a @ (sst_difference(counts) - sst_difference(mu))
        ct = a @ (m.sst_trace_cov if m.sst_trace_cov is not None else 0.0 * covs["edge"]) @ a.T
        for x, c in covs.items():
            cm = a @ c @ a.T
            w = np.linalg.solve(np.linalg.cholesky(cm), r.T).T
            chi = (w**2).sum(axis=1) / a.shape[0]
            lt = np.linalg.cholesky(cm + ct)
            tw = np.linalg.solve(lt, np.linalg.solve(lt, ct).T)
            print(json.dumps({
                "run": m.run.name, "crosstalk_pairs": x, "dof": int(a.shape[0]),
                "replicas": n_replicas, "mean_chi2_dof": round(float(chi.mean()), 4),
                "se": round(float(chi.std(ddof=1) / np.sqrt(n_replicas)), 4),
                "cov_share_dof": round(float(np.trace(np.cov(w.T))) / a.shape[0], 4),
                "trace_term_chi2_units": round(float(np.trace(tw)), 2),
                "cov_cpu_s": round(cpu_cov, 2), "load_avg_1min": os.getloadavg()[0],
            }), flush=True)  # fmt: skip


def fit_files(paths: list[str]) -> None:
    """The ``--fit-files`` mode (module notes)."""
    from spadscan import calibrate as cal
    from spadscan.measurement import read_measurement

    for k, path in enumerate(paths):
        c0 = time.process_time()
        models = cal.build_models(read_measurement(path), seed=k)
        f = cal.fit(models)
        g = cal.gof(models, f)
        kept = [m.sst_trace_cov for m in models]
        for m in models:
            m.sst_trace_cov = None
        g0 = cal.gof(models, f)
        for m, c in zip(models, kept, strict=True):
            m.sst_trace_cov = c
        priors = {key: (f.nuisance[key] - 1.0) / sg for key, sg in cal.trace_priors(models).items()}
        print(json.dumps({
            "file": path, "trace_seed": k, "statistic": round(g["statistic"], 2),
            "dof": g["dof"], "p_value": g["p_value"], "n_free": f.n_free,
            "per_run": {n: [round(v["statistic"], 2), v["dof"]] for n, v in g["per_run"].items()},
            "per_run_without_trace_cov": {n: round(v["statistic"], 2)
                                          for n, v in g0["per_run"].items()},
            "prior_terms": round(sum(v * v for v in priors.values()), 3),
            "cpu_s": round(time.process_time() - c0, 1), "load_avg_1min": os.getloadavg()[0],
        }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
