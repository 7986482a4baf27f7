"""Speed of one expected histogram: 333 bins, 16 SPADs, one architecture, one core.

The lab timing (12 MHz, 250 ps bins: 333 bins = 83.25 ns, the whole cycle), Table II
SPADs (passive, afterpulsing, crosstalk, 150 ps jitter), 10 klux background
(1.8e6 detected counts/s per SPAD) and 5 signal photons per cycle spread unevenly
over the 16 SPADs, so that no two SPADs share a solution. Prints JSON: the median
and minimum wall and CPU (process) time of repeated runs per architecture (the
whole path: carrier counts, chain, crosstalk, jitter, architecture), with and
without crosstalk, and the load of the machine (shared with other engineers: the
minimum CPU time is the better figure of what the code costs on one core).

    PYTHONPATH=. python benchmarks/bench_expected.py [--repeats 30]
    PYTHONPATH=. python benchmarks/bench_expected.py --fit [--fit-cycles 20000]

``--fit``: the fit a calibration runs. Ten SST histograms (333 bins, 16 SPADs, passive
Table II SPADs) of a lab sweep (signal 0.5-20 photons, delays 10-60 ns, room light)
are simulated by the Monte-Carlo, and the expected model is fitted to all ten at once
in ten parameters (signal scale, background, delay offset, return FWHM, dead time,
comparator threshold, jitter FWHM, afterpulse probability and time constant, crosstalk
scale) from a start 10-30 % off, by ``scipy.optimize.least_squares`` (trust region,
Jacobian by forward finite differences: 11 evaluations of the ten histograms each;
bounds 0.05-5x the true values, delay offset +-2 ns).
Residuals: the differenced SST histograms over their variances at the start point
(``sst_difference_covariance(method="pulses")``: cheap weights; the estimator does
not need the exact covariance, the test does). Prints the CPU and wall time of the
fit, its evaluations, each parameter's start, fit, error and pull (true value in
sigma; the error with the exact covariance of the residuals, the sandwich
:math:`(J^TJ)^{-1} J^T C J (J^TJ)^{-1}`, beside the diagonal weights' own), and the
exact goodness of fit at the end (``sst_difference_covariance``, ``chi2_test``).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--fit", action="store_true")
    ap.add_argument("--fit-cycles", type=int, default=20000)
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    if args.fit:
        fit(args.fit_cycles)
        return
    from detector.params import SpadParams
    from expected.histograms import expected_histograms
    from expected.validation import gaussian_flux
    from raycast.sensor import SensorLayout
    from tdc.params import TdcParams

    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)
    base = dict(
        pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9,
        dead_time_model="passive", pulse_width_s=0.0, dcr_cps=65.0, afterpulse_prob=0.002,
        afterpulse_tau_s=20e-9, crosstalk_h=0.03021, crosstalk_v=0.01087, crosstalk_d=0.00725,
        jitter_fwhm_s=150e-12,
    )  # fmt: skip
    period = 1 / 12e6
    tdc = TdcParams(bin_s=250e-12, window_s=333 * 250e-12, sst_bits=4)
    weights = np.linspace(0.5, 1.5, 16)
    out: dict[str, object] = {
        "bins": tdc.n_bins,
        "spads": 16,
        "load_avg_1min": os.getloadavg()[0],
        "cpus": os.cpu_count(),
    }
    for label, xt in (("table_ii", 1.0), ("no_crosstalk", 0.0)):
        spad = SpadParams(**{**base, "crosstalk_h": 0.03021 * xt, "crosstalk_v": 0.01087 * xt,
                             "crosstalk_d": 0.00725 * xt})  # fmt: skip
        flux = gaussian_flux(layout, spad, period_s=period, signal_photons=5.0, delay_s=20e-9,
                             background_cps=1.8e6, weights=weights)  # fmt: skip
        res = {}
        for name in ("sst", "first_photon", "multi_event", "coincidence"):
            expected_histograms(flux, spad, tdc, [name])  # compile, tables cached
            wall, cpu = [], []
            for _ in range(args.repeats):
                t, c = time.perf_counter(), time.process_time()
                expected_histograms(flux, spad, tdc, [name])
                wall.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
            res[name] = {
                "wall_median_ms": 1e3 * float(np.median(wall)),
                "wall_min_ms": 1e3 * float(np.min(wall)),
                "cpu_median_ms": 1e3 * float(np.median(cpu)),
                "cpu_min_ms": 1e3 * float(np.min(cpu)),
            }
        out[label] = res
    print(json.dumps(out, indent=1))


FIT_NAMES = ("signal_scale", "background_cps", "delay_offset_s", "fwhm_s", "dead_time_s",
             "comparator_threshold", "jitter_fwhm_s", "afterpulse_prob", "afterpulse_tau_s",
             "crosstalk_scale")  # fmt: skip


def fit(n_cycles: int) -> None:
    """The ten-parameter fit over ten histograms (module notes)."""
    import dataclasses

    from scipy import linalg, optimize

    import detector
    import tdc as tdc_mod
    from detector.params import SpadParams
    from expected.architectures import BinGrid, expected_sst
    from expected.macro_pixel import solve_macro_pixel
    from expected.noise import chi2_test, sst_difference, sst_difference_covariance
    from expected.validation import gaussian_flux
    from raycast.sensor import SensorLayout
    from tdc.params import TdcParams

    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)
    tdc = TdcParams(bin_s=250e-12, window_s=333 * 250e-12, sst_bits=4)
    grid = BinGrid.from_tdc(tdc)
    period = 1 / 12e6
    weights = np.linspace(0.5, 1.5, 16)
    signals = np.geomspace(0.5, 20.0, 10)
    delays = np.linspace(10e-9, 60e-9, 10)
    truth = np.array([1.0, 1e5, 0.0, 4e-9, 10e-9, 0.5, 150e-12, 0.002, 20e-9, 1.0])
    base = SpadParams(
        pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9,
        dead_time_model="passive", pulse_width_s=0.0, dcr_cps=65.0, afterpulse_prob=0.002,
        afterpulse_tau_s=20e-9, crosstalk_h=0.03021, crosstalk_v=0.01087,
        crosstalk_d=0.00725, jitter_fwhm_s=150e-12,
    )  # fmt: skip

    def setup(x: np.ndarray) -> tuple[SpadParams, list]:
        spad = dataclasses.replace(
            base, dead_time_s=x[4], comparator_threshold=x[5], jitter_fwhm_s=x[6],
            afterpulse_prob=x[7], afterpulse_tau_s=x[8], crosstalk_h=0.03021 * x[9],
            crosstalk_v=0.01087 * x[9], crosstalk_d=0.00725 * x[9],
        )  # fmt: skip
        fluxes = [
            gaussian_flux(
                layout,
                spad,
                period_s=period,
                signal_photons=x[0] * mu,
                delay_s=d + x[2],
                fwhm_s=x[3],
                background_cps=x[1],
                weights=weights,
            )  # fmt: skip
            for mu, d in zip(signals, delays, strict=True)
        ]
        return spad, fluxes

    def model(x: np.ndarray) -> tuple[list[np.ndarray], list]:
        spad, fluxes = setup(x)
        sols = [solve_macro_pixel(f, spad, max_step_s=grid.bin_s) for f in fluxes]
        return [n_cycles * expected_sst(s, tdc, grid) for s in sols], sols

    spad_t, fluxes_t = setup(truth)
    t0 = time.perf_counter()
    data = []
    for k, f in enumerate(fluxes_t):
        ev = detector.simulate(f, spad_t, n_cycles=n_cycles, rng=np.random.default_rng(k),
                               threads=1)  # fmt: skip
        data.append(np.asarray(tdc_mod.run_architectures(ev, tdc, ["sst"])["sst"].counts[0],
                               dtype=np.float64))  # fmt: skip
    t_mc = time.perf_counter() - t0
    start = truth * np.array([0.8, 1.3, 1.0, 1.2, 0.9, 1.15, 1.3, 1.5, 0.8, 0.7])
    start[2] = 0.2e-9  # 200 ps delay offset
    scale = np.array([1.0, 1e5, 1e-9, 1e-9, 1e-8, 1.0, 1e-10, 1e-3, 1e-8, 1.0])
    _, sols0 = model(start)
    sig = [np.sqrt(np.maximum(np.diag(sst_difference_covariance(s, tdc, grid, n_cycles,
                                                                method="pulses")), 1.0))
           for s in sols0]  # fmt: skip
    d_data = [sst_difference(h) for h in data]
    evals = [0]

    def residuals(u: np.ndarray) -> np.ndarray:
        evals[0] += 1
        hists, _ = model(u * scale)
        return np.concatenate([(d - sst_difference(m)) / s
                               for d, m, s in zip(d_data, hists, sig, strict=True)])  # fmt: skip

    c0, w0 = time.process_time(), time.perf_counter()
    lower = truth * 0.05
    upper = truth * 5.0
    lower[2], upper[2] = -2e-9, 2e-9
    upper[5] = 0.95  # comparator threshold, a fraction of the excess bias
    res = optimize.least_squares(residuals, start / scale, method="trf", diff_step=1e-4,
                                 bounds=(lower / scale, upper / scale), x_scale="jac",
                                 xtol=1e-6, ftol=1e-8)  # fmt: skip
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    jac = res.jac
    # a parameter the histograms do not move (its Jacobian column exactly 0: the jitter
    # FWHM once the trust region has taken it below a tenth of the 250 ps step, where
    # the jitter weights are one shift) is unconstrained: no error, the others without it
    free = np.any(jac != 0.0, axis=0)
    err = np.full(len(scale), np.nan)
    cov = np.linalg.inv(jac[:, free].T @ jac[:, free])
    err[free] = np.sqrt(np.diag(cov)) * scale[free]
    xf = res.x * scale
    hists, sols = model(xf)
    c1 = time.process_time()
    covs = [sst_difference_covariance(s, tdc, grid, n_cycles) for s in sols]
    cpu_gof = time.process_time() - c1
    gof = [chi2_test(d, sst_difference(h), c)
           for d, h, c in zip(d_data, hists, covs, strict=True)]  # fmt: skip
    # the errors with the exact covariance of the weighted residuals (the fit's weights
    # are diagonal, so its own (J^T J)^-1 is not the parameters' covariance): sandwich
    jw = (jac / scale[None, :])[:, free]
    cw = linalg.block_diag(*[c / np.outer(sg, sg) for c, sg in zip(covs, sig, strict=True)])
    bread = np.linalg.inv(jw.T @ jw)
    err_exact = np.full(len(scale), np.nan)
    err_exact[free] = np.sqrt(np.diag(bread @ jw.T @ cw @ jw @ bread))
    chi2 = sum(g.chi2 for g in gof)
    dof = sum(g.dof for g in gof) - int(free.sum())
    from scipy import stats

    out = {
        "histograms": 10, "bins": grid.n_bins, "spads": 16, "cycles_per_histogram": n_cycles,
        "load_avg_1min": os.getloadavg()[0], "monte_carlo_wall_s": round(t_mc, 1),
        "fit_cpu_s": round(cpu, 2), "fit_wall_s": round(wall, 2),
        "residual_evaluations": evals[0], "jacobian_evaluations": int(res.njev or 0),
        "status": res.message,
        "parameters": {
            n: {"start": float(a), "fit": float(b),
                "error_diag_weights": float(e) if np.isfinite(e) else None,
                "error": float(ee) if np.isfinite(ee) else None, "true": float(t),
                "pull": float((b - t) / ee) if np.isfinite(ee) and ee > 0 else None}
            for n, a, b, e, ee, t in zip(FIT_NAMES, start, xf, err, err_exact, truth,
                                         strict=True)
        },
        "gof_exact": {"chi2": round(chi2, 1), "dof": dof,
                      "p_value": float(stats.chi2.sf(chi2, dof)), "cpu_s": round(cpu_gof, 1)},
    }  # fmt: skip
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
