"""Benchmark of the SPAD Monte-Carlo on the automotive active column; prints one JSON object.

Scenario (issue 3): the ``automotive`` preset's active column of 120 x 4 SPADs
(30 macro-pixels of 4 x 4), 100 laser cycles of 1/750 kHz = 1.33 us, laser
off, the background of a 30 %-reflective Lambertian scene at 10 klux seen
through the automotive receiver, every Table II effect on (PDP, fill factor,
passive recharge with the 10 ns dead time, DCR, afterpulsing, crosstalk,
jitter). The background per SPAD is computed analytically from the preset:

    L = rho E / pi                                   [W m^-2 sr^-1]
    P = L T A_ap p^2 / f^2,  T = T_lens T_filter,  A_ap = pi D^2 / 4      [W]
    rate = P / (h c / lambda)                        [photons/s]

(radiance of the diffuse scene, imaged by a lens of diameter D and focal
length f onto a SPAD pitch cell p^2: the cell sees the solid angle p^2 / f^2).

Baseline in the same run: the time numpy's default generator needs on one
thread to draw three uniform variates per simulated avalanche (an avalanche
needs at least an arrival time, an afterpulse draw and a crosstalk draw).
Targets on the 2-core development machine: >= 3e7 avalanches/s and a wall
time within 4x of that floor.

``--rows R --cols C --flux-cps F`` run another workload the same way (a
constant incident rate F on every SPAD of an R x C array): ``--rows 4 --cols 4
--cycles 1000 --flux-cps 5e7`` is ``spadscan spad --flux-cps 5e7``'s, whose
printed rate (wall and per CPU-s) is held to this one's (issue 15).

``--arrival-split`` adds ``arrival_split``: the CPU of each step a background
arrival takes before ``advance`` sees it, per arrival, on blocks of 16384 arrivals
of the same column's tables (the kernels called as ``detector.monte_carlo`` calls
them, their caches warm): the uniform and the exponential of ``_sfc64.fill`` and
``_kernels.background_batch`` (issue 15: where a background arrival's time goes).

Run: ``python benchmarks/bench_detector.py [--repeat N] [--cycles N] [--rows R --cols C
--flux-cps F] [--arrival-split]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time

import numba
import numpy as np

from detector import constant_flux, simulate
from optics.ambient import AmbientParams
from raycast.sensor import SensorLayout
from spadscan.config import load_config, resolve_config


def background_per_spad_cps(cfg, reflectivity: float, lux: float) -> dict[str, float]:
    """Incident background photon rate on one SPAD pitch cell, from the preset [1/s]."""
    rx, filt, laser = cfg.receiver, cfg.filter, cfg.laser
    e_w_m2 = AmbientParams.from_lux(lux).irradiance_w_m2
    radiance = reflectivity * e_w_m2 / math.pi
    transmission = rx.lens_transmission * filt.transmission
    aperture_m2 = math.pi * rx.lens_diameter_m**2 / 4.0
    pitch_m, focal_m = cfg.spad.pitch_m, rx.lens_focal_length_m
    power_w = radiance * transmission * aperture_m2 * pitch_m**2 / focal_m**2
    photon_j = laser.photon_energy_j
    return {
        "irradiance_w_m2": e_w_m2,
        "radiance_w_m2_sr": radiance,
        "transmission": transmission,
        "power_per_spad_w": power_w,
        "incident_cps": power_w / photon_j,
    }


def arrival_split(flux, spad, layout, seed: int, size: int = 16384, calls: int = 300) -> dict:
    """CPU ns per background arrival of the variates and of ``background_batch``.

    The tables are the ones ``detector.monte_carlo`` builds for ``flux`` (stage
    table, jitter quantiles, source table with its alias); each figure is the
    least of five rounds of ``calls`` calls on one block of ``size`` arrivals
    (``time.process_time``).
    """
    from detector import _kernels as K
    from detector import _sfc64
    from detector import monte_carlo as mc

    nb, stage = mc._stage_tables(
        layout.n_rows, layout.n_cols, spad.crosstalk_h, spad.crosstalk_v,
        spad.crosstalk_d, spad.afterpulse_prob,
    )  # fmt: skip
    jit_zd, jit_tail = mc._jitter_tables()
    bg = np.ascontiguousarray(flux.background_rate_cps, np.float64)
    src, alias, total = K.source_table(
        bg, spad.detection_efficiency, spad.dcr_per_spad(layout.n_spad), stage
    )
    state = _sfc64.state_of(np.random.SFC64(seed))
    ua, ea, rem, empty = np.empty(size), np.empty(size), np.empty(size), np.empty(0)
    batch = np.empty(size, K.BATCH_DTYPE)
    sigma, tail_f, tail_tau = (
        spad.jitter_sigma_s, spad.jitter_tail_fraction, spad.jitter_tail_tau_s
    )  # fmt: skip
    et = np.empty(size) if tail_f > 0.0 else empty

    def batch_call() -> None:
        K.background_batch(ua, ea, et, 1.0 / total, sigma, tail_f, tail_tau, src, alias,
                           stage, jit_zd, jit_tail, rem, batch)  # fmt: skip

    def ns(f) -> float:
        f()
        best = math.inf
        for _ in range(5):
            c0 = time.process_time()
            for _ in range(calls):
                f()
            best = min(best, (time.process_time() - c0) / (calls * size) * 1e9)
        return best

    _sfc64.fill(state, ua, ea)
    return {
        "block_arrivals": size,
        "uniform_ns": ns(lambda: _sfc64.fill(state, ua, empty)),
        "exponential_ns": ns(lambda: _sfc64.fill(state, empty, ea)),
        "background_batch_ns": ns(batch_call),
        "tail_exponential_drawn": tail_f > 0.0,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="timed runs (median) [15]")
    ap.add_argument("--cycles", type=int, default=100, help="laser cycles [100]")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--rows", type=int, default=None, help="SPAD rows [the active column's, 120]")
    ap.add_argument("--cols", type=int, default=None, help="SPAD columns [4]")
    ap.add_argument(
        "--flux-cps",
        type=float,
        default=None,
        help="incident photons/s per SPAD instead of the 10 klux background "
        "(with --rows 4 --cols 4 --cycles 1000 --flux-cps 5e7: spadscan spad's workload)",
    )
    ap.add_argument(
        "--arrival-split",
        action="store_true",
        help="also time the variates and background_batch per background arrival",
    )
    args = ap.parse_args(argv)

    cfg = resolve_config(load_config("automotive"))
    rx, spad = cfg.receiver, cfg.spad
    rows = rx.sensor_rows if args.rows is None else args.rows
    cols = rx.sensor_cols if args.cols is None else args.cols
    layout = SensorLayout(
        n_rows=rows,
        n_cols=cols,
        pitch_m=spad.pitch_m,
        macro_size=math.gcd(rows, cols, rx.macro_size),  # as spadscan spad makes it
    )
    period_s = 1.0 / cfg.laser.rep_rate_hz
    bg = background_per_spad_cps(cfg, reflectivity=0.3, lux=10_000.0)
    if args.flux_cps is not None:
        bg = {"incident_cps": args.flux_cps}
    flux = constant_flux(layout, bg["incident_cps"], period_s)
    seeds = np.random.SeedSequence(args.seed).spawn(args.repeat + 1)

    # warm-up: compile or load the numba cache, touch every code path once
    warm = simulate(flux, spad, n_cycles=args.cycles, rng=np.random.default_rng(seeds[0]))
    sim_s, cpu_s, floor_s, counts = [], [], [], []
    for child in seeds[1:]:
        rng = np.random.default_rng(child)
        t0, c0 = time.perf_counter(), time.process_time()
        ev = simulate(flux, spad, n_cycles=args.cycles, rng=rng)
        sim_s.append(time.perf_counter() - t0)
        cpu_s.append(time.process_time() - c0)  # both threads (the helper makes blocks)
        counts.append(len(ev))
        rng_floor = np.random.default_rng(child)
        t0 = time.perf_counter()
        rng_floor.random(3 * len(ev))
        floor_s.append(time.perf_counter() - t0)
    wall = statistics.median(sim_s)
    floor = statistics.median(floor_s)
    n_ev = statistics.median_low(counts)
    by_cause = warm.counts_by_cause()
    out = {
        "benchmark": "detector",
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        },
        "versions": {
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "numba": numba.__version__,
        },
        "parameters": {
            "preset": "automotive",
            "n_spad": layout.n_spad,
            "rows": layout.n_rows,
            "cols": layout.n_cols,
            "n_cycles": args.cycles,
            "period_s": period_s,
            "reflectivity": None if args.flux_cps is not None else 0.3,
            "lux": None if args.flux_cps is not None else 10_000.0,
            **bg,
            "detected_cps_per_spad": bg["incident_cps"] * spad.detection_efficiency,
            "dead_time_model": spad.dead_time_model,
            "repeat": args.repeat,
        },
        "avalanches": n_ev,
        "avalanches_by_cause": by_cause,
        "wall_s": wall,
        "wall_s_min": min(sim_s),
        "avalanches_per_s": n_ev / wall,
        # CPU time of the process (both threads), median: what other users' load
        # inflates far less than the wall time; spadscan spad prints the same figure
        "cpu_s": statistics.median(cpu_s),
        "avalanches_per_cpu_s": n_ev / statistics.median(cpu_s),
        "floor_3_uniforms_s": floor,
        "wall_over_floor": wall / floor,
        "targets": {
            "avalanches_per_s_min": 3e7,
            "wall_over_floor_max": 4.0,
            "met": bool(n_ev / wall >= 3e7 and wall / floor <= 4.0),
        },
    }
    if args.arrival_split:
        out["arrival_split"] = arrival_split(flux, spad, layout, args.seed)
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
