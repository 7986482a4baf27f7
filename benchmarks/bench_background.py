"""Each SPAD's background coupling on line-scan columns: plain, ratio, adaptive and coverage.

Issue 15 ("accuracy at speed"): at the automotive preset's 2500 receiver rays
per column ~5 rays land on each SPAD. For a few columns of the ``street``
frame this traces the column with the frame's 2500 rays (each mode three times): the
plain per-SPAD estimate (``background="rays"``), the ratio estimator
(``"ratio"``: ``raycast.estimator.background_ratio``), the adaptive
quadrature the scan uses (``"adaptive"``: ``raycast.estimator.adaptive_background``)
and the exact coverage of each SPAD's image by the faces it sees (``"coverage"``:
``raycast.coverage.coverage_background``, ``numerics.line_background = "coverage"``),
against ``--reference-rays`` plain rays (default 4e6, ~8300 per SPAD) traced
as two independent halves, whose difference gives the reference's own
per-SPAD error (``reference_rel_rms``). Per column and estimator it prints
the relative error of each SPAD over the SPADs the reference sees lit (rms,
95th percentile, worst, fraction beyond 5 %; ``rel_rms_net`` is the rms less
the reference's own, in quadrature), the same with each error relative to
max(coupling, 1 % of the column's mean) (``floor_rms_net``: a SPAD that sees
a sliver of a surface counts by its absolute error), the SPADs left at zero,
the array mean, the rays traced and the CPU time of the whole trace (min of 3).

``--levels N`` sets ``numerics.background_levels`` (the adaptive quadrature's
depth, the preset's 3 by default; 4 is the finer point of the trade, docs/scan.md).

``--sweep`` adds every SPAD of every column of the frame (ratio, adaptive and coverage) against
``full_background`` at 1024 rays per SPAD, every ray traced (``levels=5``, a
scramble of its own seed; compared with the plain reference on the columns
above, and its own per-SPAD error from a second independent scramble on every
``--reference-error-every``-th column): per estimator the per-SPAD error
(rms, median, 99th percentile, worst, SPADs beyond 5 %, and beyond 5 % plus
three of the reference's own sigma), the columns with a SPAD beyond 5 %, the
per-column rms (median, columns over 5 %), the same with errors relative to
max(coupling, 1 % of the column's mean), where the failing SPADs are (their
coupling against the column's mean; SPADs next to a SPAD that sees the sky),
and the trace's CPU time over the frame (one thread, per column). Earlier
versions took the tree with ``tolerance=-1`` at 256 rays per SPAD as the
reference, which did not split cells whose nine rays all saw zero (sky,
windows that mirror it): SPADs partly lit there were zero in it.

``--classify`` (with ``--sweep``) also tallies each estimator's SPADs by what the
reference's rays met in them (:data:`CLASSES`, the first that holds: a mirror
seen in a mirror, a mirror's border, an edge inside a reflection, a uniform
reflection, a sky boundary, a thin object (a radiance factor on a strip across
the SPAD or an island in it, narrower than half a pitch), an edge, uniform),
per class the SPADs beyond 5 % by coupling over the column's mean and their
share of the error in counts (|error| x coupling: the background counts are
proportional to the coupling); ``--save PATH`` writes every lit SPAD
(reference, estimates, features) to an ``.npz``.

``--paired-cpu N`` only times the trace of every N-th column, the modes
alternated column by column (min of 3 each), for a CPU comparison at one load.

    python benchmarks/bench_background.py [--columns 10 96 150] [--reference-rays 4000000]
        [--sweep [--reference-error-every 4] [--classify [--save PATH]]] [--paired-cpu N]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

MODES = ("rays", "ratio", "adaptive", "coverage")
# the sweep's reference: full_background at 1024 rays per SPAD, two independent scrambles
REFERENCE_SEEDS = (7, 8)
# --classify: a SPAD "sees" a part of its image when that part holds this share of its weight
_SHARE_EPS = 1e-3
CLASSES = (
    "mirror in mirror",
    "reflection: mirror's border",
    "reflection: edge in it",
    "reflection: uniform",
    "sky boundary",
    "thin object: a strip or island under half a pitch",
    "edge",
    "uniform",
)
BRIGHTNESS_EDGES = (0.0, 0.01, 0.1, 1.0, np.inf)  # coupling / column mean


def _reference_features(scene, quad, pose, max_bounces: int) -> tuple[np.ndarray, dict]:
    """``full_background`` of ``quad`` (the same walk and sums) and per SPAD what its rays met.

    Per SPAD, shares of its quadrature weight: rays into the sky (``sky``), through
    one mirror or more (``mirror``, ``mirror2``: two or more), the number of distinct
    radiance factors (``n_factor``, relative 1e-9; each above ``_SHARE_EPS``) and the
    smallest such factor's share (``minority``), how many of them fill a region
    narrower than half a pitch in it (``narrow``: area over longest extent) that
    touches none of its sides or two opposite ones only (a thin object's, not an
    edge's), and the
    same count over the rays through a mirror (``n_factor_reflected``).
    """
    from raycast.estimator import _radiance_walk

    q, d = quad.q.reshape(-1, 3), quad.d.reshape(-1, 3)
    landed = np.flatnonzero(quad.spad >= 0)
    spad, w = quad.spad[landed], quad.weight[landed]
    n = len(landed)
    sky = np.zeros(n, bool)
    mirrors = np.zeros(n, np.int64)  # the mirrors a ray met (escaped or not after them)

    def record(bounce, ray, geom, prim, t, dd) -> None:
        if bounce == 0:
            sky[:] = geom < 0
        mirrors[ray] = bounce

    factor = _radiance_walk(scene, q[landed], d[landed], pose, max_bounces, record)
    n_spad = quad.n_spad
    ref = np.bincount(spad, w * factor, minlength=n_spad)
    total = np.bincount(spad, w, minlength=n_spad)
    tot = np.maximum(total, 1e-300)

    def share(mask: np.ndarray) -> np.ndarray:
        return np.bincount(spad[mask], w[mask], minlength=n_spad) / tot

    # distinct factors per SPAD, each with its share of the weight
    key = np.round(np.log(np.maximum(factor, 1e-30)) * 1e8).astype(np.int64)
    key[factor <= 0.0] = np.iinfo(np.int64).min
    pair, inv = np.unique(np.stack([spad, key], 1), axis=0, return_inverse=True)
    inv = inv.ravel()
    pw = np.bincount(inv, w) / tot[pair[:, 0]]
    big = pw > _SHARE_EPS
    n_factor = np.bincount(pair[big, 0], minlength=n_spad)
    minority = np.ones(n_spad)
    np.minimum.at(minority, pair[big, 0], pw[big])
    # each factor's region in the SPAD: narrower than half a pitch (its area over its
    # longest extent on the quadrature's grid of pitch / 2**levels cells)?
    gi, gj = np.divmod(landed, quad.q.shape[1])
    ext = np.zeros((len(pair), 4), np.int64)
    ext[:, 0] = ext[:, 2] = np.iinfo(np.int64).max
    np.minimum.at(ext[:, 0], inv, gi)
    np.maximum.at(ext[:, 1], inv, gi)
    np.minimum.at(ext[:, 2], inv, gj)
    np.maximum.at(ext[:, 3], inv, gj)
    cells = np.bincount(inv)
    longest = np.maximum(ext[:, 1] - ext[:, 0], ext[:, 3] - ext[:, 2]) + 1
    # ... and a thin object's, not an edge's: it touches no side of the SPAD, or two
    # opposite sides and neither of the other two (a strip across it)
    box = np.zeros((n_spad, 4), np.int64)
    box[:, 0] = box[:, 2] = np.iinfo(np.int64).max
    np.minimum.at(box[:, 0], spad, gi)
    np.maximum.at(box[:, 1], spad, gi)
    np.minimum.at(box[:, 2], spad, gj)
    np.maximum.at(box[:, 3], spad, gj)
    # touches a side: holds over a quarter of the rays in the SPAD's band of an eighth
    # of a pitch along it (low a, high a, low b, high b)
    band = max(1, quad.pitch_cells // 8)
    rel = np.stack([gi - box[spad, 0], box[spad, 1] - gi, gj - box[spad, 2], box[spad, 3] - gj])
    side = np.zeros((len(pair), 4), bool)
    for k in range(4):
        inband = rel[k] < band
        per_pair = np.bincount(inv[inband], minlength=len(pair))
        per_spad = np.bincount(spad[inband], minlength=n_spad)
        side[:, k] = per_pair > 0.25 * per_spad[pair[:, 0]]
    across_a = side[:, 0] & side[:, 1] & ~side[:, 2] & ~side[:, 3]
    across_b = side[:, 2] & side[:, 3] & ~side[:, 0] & ~side[:, 1]
    shape = ~side.any(axis=1) | across_a | across_b
    narrow = big & shape & (cells / longest < 0.5 * quad.pitch_cells)
    n_narrow = np.bincount(pair[narrow, 0], minlength=n_spad)
    refl = mirrors >= 1
    pair_r, inv_r = np.unique(np.stack([spad[refl], key[refl]], 1), axis=0, return_inverse=True)
    pw_r = np.bincount(inv_r.ravel(), w[refl]) / tot[pair_r[:, 0]]
    n_factor_r = np.bincount(pair_r[pw_r > _SHARE_EPS, 0], minlength=n_spad)
    return ref, {
        "sky": share(sky),
        "mirror": share(refl),
        "mirror2": share(mirrors >= 2),
        "n_factor": n_factor,
        "minority": minority,
        "narrow": n_narrow,
        "n_factor_reflected": n_factor_r,
    }


def _classify(feat: dict) -> np.ndarray:
    """Each SPAD's class (index into CLASSES): the first that holds, in that order."""
    eps = _SHARE_EPS
    cls = np.full(len(feat["sky"]), len(CLASSES) - 1)
    tests = (
        feat["mirror2"] > eps,
        (feat["mirror"] > eps) & (feat["mirror"] < 1 - eps),
        (feat["mirror"] > eps) & (feat["n_factor_reflected"] > 1),
        feat["mirror"] > eps,
        (feat["sky"] > eps) & (feat["sky"] < 1 - eps),
        (feat["n_factor"] > 1) & (feat["narrow"] > 0),
        feat["n_factor"] > 1,
    )
    for k in range(len(tests) - 1, -1, -1):
        cls[tests[k]] = k
    return cls


def _class_table(e, ref, mean, cls) -> dict:
    """Per class: SPADs, those beyond 5 %, by brightness, and their share of the counts' error."""
    abs_err = np.abs(e) * ref  # the error in counts (coupling x the same irradiance)
    bad = np.abs(e) > 0.05
    bright = ref / mean
    out: dict = {
        "counts_weighted_rel_error": float(abs_err.sum() / ref.sum()),
        "counts_weighted_rel_error_beyond_5pct_spads": float(abs_err[bad].sum() / ref.sum()),
        "counts_share_of_spads_beyond_5pct": float(ref[bad].sum() / ref.sum()),
    }
    for k, name in enumerate(CLASSES):
        m = cls == k
        mb = m & bad
        out[name] = {
            "spads": int(m.sum()),
            "beyond_5pct": int(mb.sum()),
            "beyond_5pct_by_coupling_over_column_mean": [
                int(np.sum(mb & (bright >= lo) & (bright < hi)))
                for lo, hi in zip(BRIGHTNESS_EDGES[:-1], BRIGHTNESS_EDGES[1:], strict=True)
            ],
            "share_of_counts_error": float(abs_err[m].sum() / max(abs_err.sum(), 1e-300)),
            "counts_weighted_rel_error_in_class": float(
                abs_err[m].sum() / max(ref[m].sum(), 1e-300)
            ),
            "beyond_5pct_over_under": [int(np.sum(mb & (e > 0))), int(np.sum(mb & (e < 0)))],
        }
    return out


def _sweep(
    ctx, trace, full_quadrature, rays: int, error_every: int, features=None, save: str = ""
) -> dict:
    """Every SPAD of every column: ratio and adaptive against the every-ray reference.

    With ``features`` (column -> (reference, features), :func:`_reference_features`)
    each estimator's SPADs are also tallied by class (:func:`_class_table`); ``save``
    writes every lit SPAD's reference, estimates and features to an ``.npz``.
    """
    n_col = len(ctx.plan.azimuth_rad)
    n_rows, n_cols = ctx.instrument.layout.n_rows, ctx.instrument.layout.n_cols
    refs, own, feats = [], [], []
    for j in range(n_col):
        if features is not None:
            ref_j, feat_j = features(j)
            refs.append(ref_j)
            feats.append(feat_j)
        else:
            refs.append(full_quadrature(j))
        if j % error_every == 0:
            other = full_quadrature(j, REFERENCE_SEEDS[1])
            lit = (refs[-1] > 0) & (other > 0)
            mean = 0.5 * (refs[-1] + other)
            scale = np.maximum(mean, 0.01 * mean.mean())
            # one reference's error: the difference of two over sqrt(2)
            own.append(((refs[-1] - other) / np.sqrt(2.0))[lit] / np.stack([mean, scale])[:, lit])
    own_rel, own_floor = (np.concatenate([o[k] for o in own]) for k in (0, 1))
    sigma = float(np.sqrt(np.mean(own_rel**2)))
    doc: dict = {
        "reference": "full_background, 1024 rays per SPAD, every ray traced (levels=5)",
        "reference_own_error_per_spad": {
            "columns": len(own),
            "rel_rms": sigma,
            "rel_p99": float(np.quantile(np.abs(own_rel), 0.99)),
            "rel_worst": float(np.max(np.abs(own_rel))),
            "spads_beyond_5pct": int(np.sum(np.abs(own_rel) > 0.05)),
            "floor_rms": float(np.sqrt(np.mean(own_floor**2))),
            "floor_worst": float(np.max(np.abs(own_floor))),
        },
        "columns": n_col,
    }
    saved: dict = {}
    if features is not None:
        lit_all = [r > 0 for r in refs]
        saved["column"] = np.concatenate([np.full(m.sum(), j) for j, m in enumerate(lit_all)])
        saved["spad"] = np.concatenate([np.flatnonzero(m) for m in lit_all])
        saved["reference"] = np.concatenate([r[m] for r, m in zip(refs, lit_all, strict=True)])
        saved["column_mean"] = np.concatenate(
            [np.full(m.sum(), r.mean()) for r, m in zip(refs, lit_all, strict=True)]
        )
        for k in feats[0]:
            saved[k] = np.concatenate([f[k][m] for f, m in zip(feats, lit_all, strict=True)])
        cls = _classify(saved)
        doc["spads_per_class"] = {name: int(np.sum(cls == k)) for k, name in enumerate(CLASSES)}
    for mode in MODES[1:]:
        rel, floor, col_rms, col_floor, where, cpu, n_rays = [], [], [], [], [], 0.0, 0
        ests = []
        for j in range(n_col):
            est, c, nr = trace(j, rays, mode, 1 + j)
            cpu, n_rays = cpu + c, n_rays + nr
            ref = refs[j]
            lit = ref > 0
            if not lit.any():
                continue
            ests.append(est[lit])
            e = (est - ref)[lit] / ref[lit]
            f = (est - ref)[lit] / np.maximum(ref, 0.01 * ref.mean())[lit]
            rel.append(e)
            floor.append(f)
            col_rms.append(float(np.sqrt(np.mean(e**2))))
            col_floor.append(float(np.sqrt(np.mean(f**2))))
            # where the SPADs beyond 5 % are: coupling / column mean, next to the sky
            grid = ref.reshape(n_rows, n_cols)
            sky = np.zeros_like(grid, bool)
            pad = np.pad(grid == 0, 1)
            for da in (-1, 0, 1):
                for db in (-1, 0, 1):
                    sky |= pad[1 + da : 1 + da + n_rows, 1 + db : 1 + db + n_cols]
            bad = np.abs(e) > 0.05
            where += list(
                zip(
                    (ref[lit] / ref.mean())[bad].tolist(),
                    sky.ravel()[lit][bad].tolist(),
                    strict=True,
                )
            )
        e, f = np.concatenate(rel), np.concatenate(floor)
        share = np.array([w[0] for w in where])
        doc[mode] = {
            "spads": int(e.size),
            "rel_rms": float(np.sqrt(np.mean(e**2))),
            "rel_rms_net": float(np.sqrt(max(np.mean(e**2) - sigma**2, 0.0))),
            "rel_median": float(np.median(np.abs(e))),
            "rel_p99": float(np.quantile(np.abs(e), 0.99)),
            "rel_worst": float(np.max(np.abs(e))),
            "spads_beyond_5pct": int(np.sum(np.abs(e) > 0.05)),
            "spads_beyond_5pct_plus_3_reference_sigma": int(np.sum(np.abs(e) > 0.05 + 3 * sigma)),
            "columns_with_a_spad_beyond_5pct": int(sum(np.any(np.abs(x) > 0.05) for x in rel)),
            "column_rel_rms_median": float(np.median(col_rms)),
            "columns_rel_rms_over_5pct": int(sum(x > 0.05 for x in col_rms)),
            "floor_worst": float(np.max(np.abs(f))),
            "floor_spads_beyond_5pct": int(np.sum(np.abs(f) > 0.05)),
            "columns_floor_rms_over_5pct": int(sum(x > 0.05 for x in col_floor)),
            "beyond_5pct_coupling_over_column_mean_quartiles": (
                np.quantile(share, [0.25, 0.5, 0.75]).tolist() if share.size else []
            ),
            "beyond_5pct_below_10pct_of_mean": int(np.sum(share < 0.1)),
            "beyond_5pct_next_to_sky": int(sum(w[1] for w in where)),
            "trace_cpu_s_whole_frame": cpu,
            "trace_cpu_ms_per_column": 1e3 * cpu / n_col,
            "rays_traced_per_column": n_rays / n_col,
        }
        if features is not None:
            saved[mode] = np.concatenate(ests)
            err = saved[mode] / saved["reference"] - 1.0
            doc[mode]["classes"] = _class_table(err, saved["reference"], saved["column_mean"], cls)
    if save and saved:
        np.savez_compressed(save, **saved)
    return doc


def _paired_cpu(trace, n_col: int, every: int, rays: int) -> dict:
    """CPU of the whole column trace per mode, the modes alternated per column (min of 3)."""
    modes = MODES[1:]
    best = {m: 0.0 for m in modes}
    columns = range(0, n_col, every)
    for j in columns:
        runs: dict[str, list[float]] = {m: [] for m in modes}
        for _ in range(3):
            for m in modes:
                runs[m].append(trace(j, rays, m, 1 + j)[1])
        for m in modes:
            best[m] += min(runs[m])
    return {
        "columns_timed": len(columns),
        "trace_cpu_ms_per_column_min_of_3": {m: 1e3 * best[m] / len(columns) for m in modes},
        "times": "CPU seconds (time.process_time), one process, threads=1, modes alternated",
    }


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
    ap.add_argument("--reference-error-every", type=int, default=4)
    ap.add_argument(
        "--classify",
        action="store_true",
        help="with --sweep: tally each estimator's SPADs by what the reference's rays met",
    )
    ap.add_argument("--save", default="", help="with --classify: every lit SPAD to this .npz")
    ap.add_argument(
        "--levels", type=int, default=None, help="numerics.background_levels [the preset's]"
    )
    ap.add_argument(
        "--paired-cpu",
        type=int,
        default=0,
        metavar="N",
        help="only time the trace of every N-th column, the modes alternated (min of 3 each)",
    )
    args = ap.parse_args()

    from raycast.estimator import (
        background_geometry,
        background_quadrature,
        full_background,
        trace_position,
    )
    from raycast.geometry import Pose
    from spadscan.config import load_config, resolve_config
    from spadscan.scan import ScanContext
    from spadscan.scenes import load_scene

    load_before = list(os.getloadavg())
    sets = [] if args.levels is None else [f"numerics.background_levels={args.levels}"]
    config = resolve_config(load_config("automotive", None, sets))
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
            background_levels=config.numerics.background_levels,  # the scan's
        )
        return r.background_coupling_m2, time.process_time() - t, r.rays_traced

    def full_quadrature(j: int, seed: int = REFERENCE_SEEDS[0]) -> np.ndarray:
        return full_background(
            bundle.scene,
            instrument,
            pose=pose_of(j),
            max_bounces=config.numerics.max_specular_bounces,
            illumination=ctx.line_beam,
            levels=5,
            seed=seed,
        )

    def reference_features(j: int) -> tuple[np.ndarray, dict]:
        pose = pose_of(j)
        quad = background_quadrature(instrument, 5, REFERENCE_SEEDS[0])
        return _reference_features(
            bundle.scene, quad, None if pose.is_identity else pose,
            config.numerics.max_specular_bounces,
        )  # fmt: skip

    if args.paired_cpu:
        doc_cpu = _paired_cpu(trace, len(ctx.plan.azimuth_rad), args.paired_cpu, args.rays)
        doc_cpu["background_levels"] = config.numerics.background_levels
        doc_cpu["load_average_before"] = load_before
        doc_cpu["load_average_after"] = list(os.getloadavg())
        print(json.dumps(doc_cpu, indent=2))
        return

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
        row["full_quadrature_1024_per_spad"] = _errors(quad, ref, diff)
        columns.append(row)
    doc: dict = {
        "setup": f"automotive street columns, {args.rays} rays, reference "
        f"{args.reference_rays} plain rays in two halves",
        "background_levels": config.numerics.background_levels,
        "one_off_cpu_s_per_instrument": one_off,
        "columns": columns,
    }

    if args.sweep:
        doc["sweep"] = _sweep(
            ctx, trace, full_quadrature, args.rays, args.reference_error_every,
            reference_features if args.classify else None, args.save,
        )  # fmt: skip
    doc["load_average_before"] = load_before
    doc["load_average_after"] = list(os.getloadavg())
    doc["times"] = "CPU seconds (time.process_time), one process, threads=1"
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
