"""What the measured data of ``data/real/`` show: bin widths, reference peaks, tails, second peaks.

Prints one JSON document (the numbers of ``docs/real_data.md``)::

    PYTHONPATH=. python benchmarks/real_data_stats.py

Peak positions are sub-bin: the three bins around a local maximum, background
subtracted, fitted by a parabola in log counts (exact for a Gaussian peak).
Bin widths come from a straight-line fit of those positions against the
distances the sensor itself reported in the same capture,
``peak_bin = b0 + d / w``; the standard error of ``w`` is the ordinary
least-squares one and, because zones of one capture share a pose, also from a
bootstrap over captures (both printed).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from raycast.brdf import lambertian  # noqa: E402
from raycast.scene import Scene  # noqa: E402
from raycast.targets import load_mesh  # noqa: E402
from spadbase.constants import C_M_S  # noqa: E402
from spadscan.importers.tcspc_irf import read_tcspc_irf  # noqa: E402
from spadscan.importers.tmf8820 import read_tmf8820  # noqa: E402
from spadscan.importers.tmf8829 import read_tmf8829  # noqa: E402

DATA = ROOT / "data" / "real"
SCENES = {
    "tall_block": ("tall_block__tall_block.json", "tall_block__tall_block.stl"),
    "pyramid": ("pyramid__pyramid.json", "pyramid__pyramid2.stl"),
    "bust": ("bust__bust.json", None),
}


def subbin_peak(h: np.ndarray, k: int, bg: float) -> float:
    """Sub-bin position of the local maximum at bin ``k`` (log-parabola of 3 bins)."""
    if k <= 0 or k >= h.size - 1:
        return float(k)
    y = np.maximum(h[k - 1 : k + 2] - bg, 0.5)
    ly = np.log(y)
    den = ly[0] - 2 * ly[1] + ly[2]
    return float(k + (0.5 * (ly[0] - ly[2]) / den if den < 0 else 0.0))


def local_maxima(h: np.ndarray, bg: float, n_sigma: float = 8.0) -> np.ndarray:
    """Bins that are local maxima standing n_sigma Poisson deviations above the background."""
    thr = bg + n_sigma * np.sqrt(max(bg, 1.0))
    k = np.arange(1, h.size - 1)
    ok = (h[k] >= h[k - 1]) & (h[k] > h[k + 1]) & (h[k] > thr)
    return k[ok]


def fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float, float]:
    """y = a + b x by least squares: a, b, se(a), se(b), rms residual."""
    a_mat = np.stack([np.ones_like(x), x], axis=1)
    coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
    res = y - a_mat @ coef
    dof = max(len(x) - 2, 1)
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.inv(a_mat.T @ a_mat)
    return float(coef[0]), float(coef[1]), *np.sqrt(np.diag(cov)).tolist(), float(np.sqrt(s2))


def match_peaks(
    hists: np.ndarray, depths: np.ndarray, bg: np.ndarray, b0: float, w: float, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(capture, sub-bin peak, reported depth) of every reported depth with a peak near b0 + d/w."""
    cap, pos, dist = [], [], []
    for i in range(hists.shape[0]):
        for z in range(hists.shape[1]):
            peaks = local_maxima(hists[i, z], bg[i, z])
            for d in depths[i, :, z]:
                if not np.isfinite(d) or peaks.size == 0:
                    continue
                k = peaks[np.argmin(np.abs(peaks - (b0 + d / w)))]
                p = subbin_peak(hists[i, z].astype(float), int(k), bg[i, z])
                if abs(p - (b0 + d / w)) < tol:
                    cap.append(i)
                    pos.append(p)
                    dist.append(d)
    return np.array(cap), np.array(pos), np.array(dist)


def bin_width_fit(hists: np.ndarray, depths: np.ndarray, bg: np.ndarray, w0: float, b00: float):
    """Iterated matching and line fit; returns the fit dict."""
    b0, w, tol = b00, w0, 3.0
    for tol in (3.0, 2.0, 1.5, 1.5):
        cap, pos, dist = match_peaks(hists, depths, bg, b0, w, tol)
        a, b, sa, sb, rms = fit_line(dist, pos)
        b0, w = a, 1.0 / b
    rng = np.random.default_rng(0)
    caps = np.unique(cap)
    boot = []
    for _ in range(200):
        pick = rng.choice(caps, caps.size)
        idx = np.concatenate([np.flatnonzero(cap == c) for c in pick])
        boot.append(1.0 / fit_line(dist[idx], pos[idx])[1])
    w_m = 1.0 / b
    return {
        "matched_peaks": int(pos.size),
        "captures": int(caps.size),
        "bin_m": w_m,
        "bin_m_se_ols": float(sb / b**2),
        "bin_m_se_bootstrap_captures": float(np.std(boot)),
        "bin_s": 2 * w_m / C_M_S,
        "bin_s_se_bootstrap": 2 * float(np.std(boot)) / C_M_S,
        "zero_distance_bin": a,
        "zero_distance_bin_se": sa,
        "residual_rms_bins": rms,
    }


def exp_tail_tau_bins(h: np.ndarray, start: int, stop: int, bg: float) -> float:
    """Decay constant [bins] of a log-linear fit of h - bg over [start, stop)."""
    y = h[start:stop].astype(float) - bg
    k = np.arange(start, stop)[y > 5 * np.sqrt(max(bg, 1.0))]
    y = y[y > 5 * np.sqrt(max(bg, 1.0))]
    if y.size < 3:
        return float("nan")
    slope = np.polyfit(k, np.log(y), 1)[0]
    return float(-1.0 / slope)


def tmf8820() -> dict:
    out: dict = {}
    all_h, all_d, all_bg = [], [], []
    for name, (js, stl) in SCENES.items():
        caps = read_tmf8820(DATA / "tmf8820_lcspc" / js)
        h = caps.histograms
        ref = caps.reference_histograms.astype(float)
        bg = np.median(h[:, :, :10], axis=2).astype(float)
        ref_bg = np.median(ref[:, :8], axis=1)
        ref_pos = [subbin_peak(r, int(np.argmax(r)), b) for r, b in zip(ref, ref_bg, strict=True)]
        d = caps.depths_m
        fit = bin_width_fit(h, d, bg, 0.0135, 14.0)
        # the tail of the strongest zone peak: decay over the 4-12 bins after the maximum,
        # where the second (table) return has not started in the strongest captures
        taus = []
        for i in range(len(caps)):
            for z in range(9):
                k = int(np.argmax(h[i, z]))
                if h[i, z, k] > 1e5:
                    taus.append(exp_tail_tau_bins(h[i, z], k + 4, k + 10, bg[i, z]))
        ref_tau = [
            exp_tail_tau_bins(r, int(np.argmax(r)) + 6, 100, b)
            for r, b in zip(ref, ref_bg, strict=True)
        ]
        entry = {
            "captures": len(caps),
            "background_counts_per_bin": {
                "median": float(np.median(bg)),
                "p5": float(np.percentile(bg, 5)),
                "p95": float(np.percentile(bg, 95)),
            },
            "peak_counts_max": int(h.max()),
            "reference_peak_bin": {
                "mean": float(np.mean(ref_pos)),
                "sd": float(np.std(ref_pos)),
                "argmax_bins": sorted({int(x) for x in ref.argmax(axis=1)}),
            },
            "reference_tail_tau_bins_median": float(np.nanmedian(ref_tau)),
            "zone_tail_tau_bins_median": float(np.nanmedian(taus)) if taus else None,
            "zone_tail_tau_bins_n": len(taus),
            "bin_fit_against_reported": fit,
        }
        if stl is not None:
            entry["geometry"] = geometry_check(caps, DATA / "tmf8820_lcspc" / stl, fit)
        out[name] = entry
        all_h.append(h)
        all_d.append(d)
        all_bg.append(bg)
    out["all"] = bin_width_fit(
        np.concatenate(all_h), np.concatenate(all_d), np.concatenate(all_bg), 0.0135, 14.0
    )
    return out


def geometry_check(caps, stl: Path, fit: dict) -> dict:
    """The centre zone's reported first distance against the pose's +z ray on the mesh."""
    scene = Scene((load_mesh(stl, lambertian(0.5)),), threads=1)
    p = caps.pose_matrices
    o = p[:, :3, 3]
    d = p[:, :3, 2]
    hits = scene.intersect(o, d)
    geo = np.where(hits.hit, hits.t, np.nan)
    rep = caps.depths_m[:, 0, 4]
    ok = np.isfinite(geo) & np.isfinite(rep)
    a, b, sa, sb, rms = fit_line(geo[ok], rep[ok])
    # the table through the centre ray against the sensor's last reported object
    return {
        "centre_rays": int(ok.sum()),
        "reported_vs_geometric": {"offset_m": a, "scale": b, "scale_se": sb, "rms_m": rms},
        "geometric_m_range": [float(np.nanmin(geo)), float(np.nanmax(geo))],
        "median_reported_minus_geometric_m": float(np.median(rep[ok] - geo[ok])),
    }


def fwhm_bins(h: np.ndarray) -> float:
    """Full width at half maximum of the highest peak of ``h`` [bins], linear interpolation."""
    k = int(np.argmax(h))
    half = h[k] / 2
    lo, hi = k, k
    while lo > 0 and h[lo - 1] > half:
        lo -= 1
    while hi < h.size - 1 and h[hi + 1] > half:
        hi += 1
    left = lo - 1 + (half - h[lo - 1]) / (h[lo] - h[lo - 1])
    right = hi + (h[hi] - half) / (h[hi] - h[hi + 1])
    return float(right - left)


def tmf8820_shapes() -> dict:
    """Peak widths, the late-bin dip and the two returns' separation per file."""
    out = {}
    for name, (js, _stl) in SCENES.items():
        caps = read_tmf8820(DATA / "tmf8820_lcspc" / js)
        h = caps.histograms.astype(float)
        bg = np.median(h[:, :, :10], axis=2)
        strong = np.argwhere(h.max(axis=2) > 1e5)
        late = h[:, :, 80:].mean(axis=2) / bg
        sep = (caps.depths_m[:, 1] - caps.depths_m[:, 0]) / 0.01415
        out[name] = {
            "zone_fwhm_bins_median": float(
                np.median([fwhm_bins(h[i, z] - bg[i, z]) for i, z in strong])
            ),
            "reference_fwhm_bins_median": float(
                np.median([fwhm_bins(r.astype(float)) for r in caps.reference_histograms])
            ),
            "late_over_early_median": float(np.median(late)),
            "late_over_early_p10": float(np.percentile(late, 10)),
            "return_separation_bins_p10_p50_p90": np.nanpercentile(sep, [10, 50, 90]).tolist(),
        }
    return out


def _readings(
    h: np.ndarray, bg: np.ndarray, depths: list[np.ndarray]
) -> tuple[dict[int, dict[str, Any]], tuple[int, dict[str, Any]] | None]:
    """The bin-width fit of each reading of the histograms (``depths[k]``: the reported
    distances, (frames, 1, histograms)), and the best one of those that match >= 300 peaks."""
    per: dict[int, dict[str, Any]] = {}
    best: tuple[int, dict[str, Any]] | None = None
    for k, d in enumerate(depths):
        fit = bin_width_fit(h, d, bg, 0.12, 3.0)
        per[k] = {
            "rms_bins": round(fit["residual_rms_bins"], 3),
            "matches": fit["matched_peaks"],
            "bin_m": round(fit["bin_m"], 5),
            "zero_bin": round(fit["zero_distance_bin"], 3),
        }
        if fit["matched_peaks"] >= 300 and (
            best is None or fit["residual_rms_bins"] < best[1]["residual_rms_bins"]
        ):
            best = (k, fit)
    return per, best


def tmf8829() -> dict:
    log = read_tmf8829(DATA / "tmf8829" / "tmf8829_log_1770799073.json.gz")
    h = log.zone_histograms[:, :, 0, :].astype(float)  # one histogram per row (16 identical)
    ref = log.reference_histograms.astype(float)
    ref_pos = [subbin_peak(r, int(np.argmax(r)), 0.0) for r in ref.reshape(-1, ref.shape[-1])]
    dist = log.distances_m[..., 0]
    nonzero = int((h[..., 55:] != 0).sum())
    bg = np.median(h[:, :, 30:50], axis=2)
    # histogram i as zone (row i, column C) for one zone column C ...
    per_col, best = _readings(h, bg, [dist[:, :, c][:, None, :] for c in range(16)])
    # ... or the other reading (issue 13): histogram i is zone (row R, column i)
    per_zone_row, best_row = _readings(h, bg, [dist[:, zr, :][:, None, :] for zr in range(16)])
    # the zones' directions: the reported positions are a pinhole projection of each zone
    xyz = np.stack([f.xyz_m[..., 0, :] for f in log.frames])  # (frames, rows, cols, 3)
    tx = np.nanmedian(xyz[..., 0] / xyz[..., 2], axis=(0, 1))  # per column
    ty = np.nanmedian(xyz[..., 1] / xyz[..., 2], axis=(0, 2))  # per row
    pitch_x, pitch_y = np.polyfit(np.arange(16), tx, 1)[0], np.polyfit(np.arange(16), ty, 1)[0]
    radial = np.linalg.norm(xyz, axis=-1) / dist
    return {
        "frames": len(log),
        "zone_tan_pitch": {"x": float(pitch_x), "y": float(pitch_y)},
        "field_of_view_deg": {
            "x": float(np.degrees(2 * np.arctan(8 * pitch_x))),
            "y": float(np.degrees(2 * np.arctan(8 * pitch_y))),
        },
        "pinhole_residual_tan_max": float(
            max(
                np.nanmax(np.abs(xyz[..., 0] / xyz[..., 2] - (np.arange(16) - 7.5) * pitch_x)),
                np.nanmax(
                    np.abs(xyz[..., 1] / xyz[..., 2] - (np.arange(16)[:, None] - 7.5) * pitch_y)
                ),
            )
        ),
        "reported_distance_is_radial": [float(np.nanmin(radial)), float(np.nanmax(radial))],
        "reference_peak_bin": {"mean": float(np.mean(ref_pos)), "sd": float(np.std(ref_pos))},
        "nonzero_counts_past_bin_54": nonzero,
        "rows_identical_within": bool(
            (log.zone_histograms == log.zone_histograms[:, :, :1, :]).all()
        ),
        "best_column": best[0] if best else None,
        "bin_fit_best_column": best[1] if best else None,
        "fit_per_column": per_col,
        "histogram_i_is_zone_row_R_column_i": {
            "best_zone_row": best_row[0] if best_row else None,
            "bin_fit_best_zone_row": best_row[1] if best_row else None,
            "fit_per_zone_row": per_zone_row,
        },
        "near_object_m": float(np.nanmedian(dist[dist < 0.5])),
        "near_object_zones_per_frame": float(np.mean(np.sum(dist < 0.5, axis=(1, 2)))),
        "wall_m_range": [float(np.nanmin(dist[dist > 0.5])), float(np.nanmax(dist))],
        "configuration": {
            k: log.configuration[k]
            for k in (
                "period",
                "iterations",
                "histogram_bins",
                "bin_shift",
                "pulse_width",
                "vcsel_period",
                "dead_time",
                "tdc_offset",
                "nr_peaks",
            )
        },
    }


def wisc() -> dict:
    out = {}
    for f in sorted((DATA / "wisc_irf").glob("*.npy")):
        irf = read_tcspc_irf(f)
        v = irf.values
        half = v[0] / 2
        # FWHM about the peak at index 0 (circular): walk both ways to half maximum
        right = int(np.argmax(v[1:] < half)) + 1
        left = int(np.argmax(v[::-1] < half))
        fwhm_bins = right + left - 1
        lo, hi = int(0.6e-9 / irf.bin_s), int(2.0e-9 / irf.bin_s)
        k2 = lo + int(np.argmax(v[lo:hi]))
        out[f.name] = {
            "bins": v.size,
            "fwhm_ps": fwhm_bins * irf.bin_s * 1e12,
            "second_peak_ns": k2 * irf.bin_s * 1e9,
            "second_over_first": float(v[k2] / v[0]),
            "sum": float(v.sum()),
            "min": float(v.min()),
            "integral_fraction_past_0p6ns": float(v[lo : v.size // 2].sum() / v.sum()),
        }
    return out


if __name__ == "__main__":
    result = {"tmf8820": tmf8820(), "tmf8820_shapes": tmf8820_shapes()}
    result |= {"tmf8829": tmf8829(), "wisc_irf": wisc()}
    print(json.dumps(result, indent=1))
