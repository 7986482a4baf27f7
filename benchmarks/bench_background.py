"""Each SPAD's background coupling on line-scan columns: plain vs ratio estimator.

Issue 15 ("accuracy at speed"): at the automotive preset's 2500 receiver rays
per column ~5 rays land on each SPAD. For a few columns of the ``street``
frame this traces the column with the frame's 2500 rays twice, with the
plain per-SPAD estimate (``background="rays"``) and with the ratio estimator
the scan uses (``background="ratio"``: ``raycast.estimator.background_ratio``),
and once with ``--reference-rays`` plain rays (default 4e6: ~8300 per SPAD,
whose own per-SPAD error is ~1.2 %, printed as ``reference_rel_se``), and
prints per column the relative error of each SPAD (rms, 95th percentile,
worst, fraction beyond 5 %) over the SPADs the reference sees lit, the
SPADs left at zero, and the CPU time of each trace (the ratio must not slow
the column), plus the one-off time of the receiver's per-SPAD geometry.

    python benchmarks/bench_background.py [--columns 10 96 150] [--reference-rays 4000000]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--columns", type=int, nargs="+", default=[10, 96, 150])
    ap.add_argument("--reference-rays", type=int, default=4_000_000)
    ap.add_argument("--rays", type=int, default=2500)
    args = ap.parse_args()

    from raycast.estimator import background_geometry, trace_position
    from raycast.geometry import Pose
    from spadscan.config import load_config, resolve_config
    from spadscan.scan import ScanContext
    from spadscan.scenes import load_scene

    load_before = list(os.getloadavg())
    config = resolve_config(load_config("automotive", None, []))
    bundle = load_scene("street", threads=1)
    ctx = ScanContext.build(config, bundle)  # computes the geometry once: time it afresh
    instrument = ctx.instrument
    assert instrument is not None  # a line scan
    instrument.__dict__.pop("_background_geometry", None)
    t0 = time.process_time()
    background_geometry(instrument)
    geometry_cpu_s = time.process_time() - t0

    def trace(j: int, rays: int, mode: str, seed: int) -> tuple[np.ndarray, float]:
        pose = Pose.azimuth_elevation(float(ctx.plan.azimuth_rad[j]))
        t = time.process_time()
        r = trace_position(
            bundle.scene,
            instrument,
            rays=rays,
            rng=np.random.default_rng(seed),
            max_bounces=config.numerics.max_specular_bounces,
            forward_rays=0,
            illumination=ctx.line_beam,
            pose=pose,
            background=mode,
        )
        return r.background_coupling_m2, time.process_time() - t

    columns = []
    for j in args.columns:
        ref, _ = trace(j, args.reference_rays, "rays", 1000 + j)
        lit = ref > 0
        row: dict = {"column": j, "spads_lit_in_reference": int(lit.sum())}
        for mode in ("rays", "ratio"):
            best = min((trace(j, args.rays, mode, 1 + j) for _ in range(3)), key=lambda x: x[1])
            est, cpu = best
            rel = (est[lit] - ref[lit]) / ref[lit]
            row[mode] = {
                "rel_rms": float(np.sqrt(np.mean(rel**2))),
                "rel_p95": float(np.quantile(np.abs(rel), 0.95)),
                "rel_worst": float(np.max(np.abs(rel))),
                "fraction_beyond_5pct": float(np.mean(np.abs(rel) > 0.05)),
                "spads_at_zero": int(np.sum(est == 0.0)),
                "array_mean_rel": float(est.mean() / ref.mean() - 1.0),
                "trace_cpu_s_min_of_3": cpu,
            }
        columns.append(row)
    # the reference's own per-SPAD error: the plain spread at `rays` scaled to its ray count
    spread = float(np.median([c["rays"]["rel_rms"] for c in columns]))
    doc = {
        "setup": f"automotive street columns, {args.rays} rays, reference "
        f"{args.reference_rays} plain rays",
        "reference_rel_se": spread * (args.rays / args.reference_rays) ** 0.5,
        "geometry_cpu_s_once_per_instrument": geometry_cpu_s,
        "columns": columns,
        "load_average_before": load_before,
        "load_average_after": list(os.getloadavg()),
        "times": "CPU seconds (time.process_time), one process, threads=1",
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
