"""Each SPAD's background coupling on line-scan columns: plain, ratio and adaptive estimators.

Issue 15 ("accuracy at speed"): at the automotive preset's 2500 receiver rays
per column ~5 rays land on each SPAD. For a few columns of the ``street``
frame this traces the column with the frame's 2500 rays three times: the
plain per-SPAD estimate (``background="rays"``), the ratio estimator
(``"ratio"``: ``raycast.estimator.background_ratio``) and the adaptive
quadrature the scan uses (``"adaptive"``: ``raycast.estimator.adaptive_background``),
against ``--reference-rays`` plain rays (default 4e6, ~8300 per SPAD) traced
as two independent halves, whose difference gives the reference's own
per-SPAD error (``reference_rel_rms``). Per column and estimator it prints
the relative error of each SPAD over the SPADs the reference sees lit (rms,
95th percentile, worst, fraction beyond 5 %; ``rel_rms_net`` is the rms less
the reference's own, in quadrature), the same with each error relative to
max(coupling, 1 % of the column's mean) (``floor_rms_net``: a SPAD that sees
a sliver of a surface counts by its absolute error), the SPADs left at zero,
the array mean, the rays traced and the CPU time of the whole trace (min of 3).

``--sweep`` adds every column of the frame against the full quadrature at
256 rays per SPAD (``adaptive_background(levels=4, tolerance=-1)``, itself
compared with the plain reference on the columns above): the distribution of
the per-column rms of each estimator and the trace's CPU time summed over the
frame (what the estimator costs per frame, one thread).

    python benchmarks/bench_background.py [--columns 10 96 150] [--reference-rays 4000000] [--sweep]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

MODES = ("rays", "ratio", "adaptive")


def _errors(est: np.ndarray, ref: np.ndarray, ref_half_diff: np.ndarray) -> dict:
    """Per-SPAD errors of ``est`` against ``ref`` (whose two halves differ by ``ref_half_diff``)."""
    lit = ref > 0
    rel = (est[lit] - ref[lit]) / ref[lit]
    ref_ms = float(np.mean((0.5 * ref_half_diff[lit] / ref[lit]) ** 2))
    scale = np.maximum(ref, 0.01 * ref.mean())[lit]
    floor = (est[lit] - ref[lit]) / scale
    floor_ref_ms = float(np.mean((0.5 * ref_half_diff[lit] / scale) ** 2))
    return {
        "rel_rms": float(np.sqrt(np.mean(rel**2))),
        "rel_rms_net": float(np.sqrt(max(np.mean(rel**2) - ref_ms, 0.0))),
        "floor_rms_net": float(np.sqrt(max(np.mean(floor**2) - floor_ref_ms, 0.0))),
        "rel_p95": float(np.quantile(np.abs(rel), 0.95)),
        "rel_worst": float(np.max(np.abs(rel))),
        "fraction_beyond_5pct": float(np.mean(np.abs(rel) > 0.05)),
        "spads_at_zero": int(np.sum(est == 0.0)),
        "lit_spads_at_zero": int(np.sum(est[lit] == 0.0)),
        "array_mean_rel": float(est.mean() / ref.mean() - 1.0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--columns", type=int, nargs="+", default=[10, 96, 150])
    ap.add_argument("--reference-rays", type=int, default=4_000_000)
    ap.add_argument("--rays", type=int, default=2500)
    ap.add_argument("--sweep", action="store_true", help="every column against the quadrature")
    args = ap.parse_args()

    from raycast.estimator import (
        adaptive_background,
        background_geometry,
        background_quadrature,
        trace_position,
    )
    from raycast.geometry import Pose
    from spadscan.config import load_config, resolve_config
    from spadscan.scan import ScanContext
    from spadscan.scenes import load_scene

    load_before = list(os.getloadavg())
    config = resolve_config(load_config("automotive", None, []))
    bundle = load_scene("street", threads=1)
    ctx = ScanContext.build(config, bundle)  # makes the per-instrument tables: time them afresh
    instrument = ctx.instrument
    assert instrument is not None  # a line scan
    one_off = {}
    tables = (("ratio_geometry", background_geometry), ("quadrature", background_quadrature))
    for name, make in tables:
        for key in [k for k in instrument.__dict__ if k.startswith("_background_")]:
            instrument.__dict__.pop(key)
        t0 = time.process_time()
        make(instrument)
        one_off[name] = time.process_time() - t0
    background_geometry(instrument)

    def pose_of(j: int) -> Pose:
        return Pose.azimuth_elevation(float(ctx.plan.azimuth_rad[j]))

    def trace(j: int, rays: int, mode: str, seed: int) -> tuple[np.ndarray, float, int]:
        t = time.process_time()
        r = trace_position(
            bundle.scene,
            instrument,
            rays=rays,
            rng=np.random.default_rng(seed),
            max_bounces=config.numerics.max_specular_bounces,
            forward_rays=0,
            illumination=ctx.line_beam,
            pose=pose_of(j),
            background=mode,
        )
        return r.background_coupling_m2, time.process_time() - t, r.rays_traced

    def full_quadrature(j: int) -> np.ndarray:
        return adaptive_background(
            bundle.scene,
            instrument,
            pose=pose_of(j),
            max_bounces=config.numerics.max_specular_bounces,
            illumination=ctx.line_beam,
            levels=4,
            tolerance=-1.0,
        )

    columns = []
    half = args.reference_rays // 2
    for j in args.columns:
        a, _, _ = trace(j, half, "rays", 1000 + j)
        b, _, _ = trace(j, half, "rays", 2000 + j)
        ref, diff = 0.5 * (a + b), a - b
        lit = ref > 0
        row: dict = {
            "column": j,
            "spads_lit_in_reference": int(lit.sum()),
            "reference_rel_rms": float(0.5 * np.sqrt(np.mean((diff[lit] / ref[lit]) ** 2))),
        }
        for mode in MODES:
            runs = [trace(j, args.rays, mode, 1 + j) for _ in range(3)]
            est, cpu, n_rays = min(runs, key=lambda x: x[1])
            row[mode] = {**_errors(est, ref, diff), "trace_cpu_s_min_of_3": cpu, "rays": n_rays}
        quad = full_quadrature(j)
        row["full_quadrature_256_per_spad"] = _errors(quad, ref, diff)
        columns.append(row)
    doc: dict = {
        "setup": f"automotive street columns, {args.rays} rays, reference "
        f"{args.reference_rays} plain rays in two halves",
        "one_off_cpu_s_per_instrument": one_off,
        "columns": columns,
    }

    if args.sweep:
        per: dict = {m: [] for m in MODES[1:]}
        cpu_s: dict = {m: 0.0 for m in MODES[1:]}
        for j in range(len(ctx.plan.azimuth_rad)):
            quad = full_quadrature(j)
            zero = np.zeros_like(quad)
            for mode in MODES[1:]:
                est, c, _ = trace(j, args.rays, mode, 1 + j)
                cpu_s[mode] += c
                e = _errors(est, quad, zero) if quad.any() else {"rel_rms": 0.0}
                per[mode].append((e["rel_rms"], e.get("floor_rms_net", 0.0)))
        doc["sweep"] = {
            "reference": "full quadrature, 256 rays per SPAD (levels=4, tolerance=-1)",
            "columns": len(ctx.plan.azimuth_rad),
            **{
                mode: {
                    "rel_rms_median": float(np.median([x[0] for x in v])),
                    "rel_rms_p90": float(np.quantile([x[0] for x in v], 0.9)),
                    "rel_rms_max": float(np.max([x[0] for x in v])),
                    "columns_rel_rms_over_5pct": int(sum(x[0] > 0.05 for x in v)),
                    "floor_rms_median": float(np.median([x[1] for x in v])),
                    "columns_floor_rms_over_5pct": int(sum(x[1] > 0.05 for x in v)),
                    "trace_cpu_s_whole_frame": cpu_s[mode],
                    "trace_cpu_ms_per_column": 1e3 * cpu_s[mode] / len(v),
                }
                for mode, v in per.items()
            },
        }
    doc["load_average_before"] = load_before
    doc["load_average_after"] = list(os.getloadavg())
    doc["times"] = "CPU seconds (time.process_time), one process, threads=1"
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
