"""`spadscan calibrate` and `spadscan predict` on the three measured data sets (issue 13).

Every data set is imported with ``spadscan import`` into ``OUT/``, split into a file the
calibration is fitted on and a file of held-out runs it never sees, calibrated with the CLI
(``spadscan calibrate TRAIN.h5 --out OUT/NAME``) and then judged on the held-out file:

- ``predict``: ``spadscan predict HELD.h5 --config OUT/NAME/calibrated.toml`` as a user would
  run it (the file's instrument with the calibrated keys, ``instrument.background_scale``
  and ``instrument.time_offset_s`` among them; nothing refitted);
- ``held_out``: the statistic of the held-out runs under the baseline fit (nuisances only)
  and under the extended fit (nuisances and named effects), both fitted on the training file
  and taken from its ``calibration.json`` (all three nuisances applied), and their relative
  gain ``(D_base - D_ext) / D_base``;
- a figure per data set, ``docs/figures/real_<name>.png``: measured, baseline and calibrated
  expected histograms of held-out runs, with the normalised residuals of both.

Splits (documented subsets, sized to a 2-core machine; the calibrations take 1-1.5 min of
CPU each since the flux keeps only a macro-pixel's rows, the TMF8820's held-out judging ~9 min
wall at load 10-14, each TMF8820 ``predict`` pass ~3 min of CPU, so ``--no-predict`` and the
four passes apart keep every command under 15 min):

- ``tmf8820``: the pyramid scene, captures 0, 16, ..., 112 (8, fit) and the other 120 (held
  out), and all 128 captures of the tall_block scene held out with the pyramid's calibration
  (the same instrument in another scene): one trace per capture, 9 zones each, nuisances
  shared; the held-out peak-bin errors and shape statistic per zone (``peak_bin_error``).
  These are all the captures with a mesh; the bust's 120 have none and cannot be modelled;
- ``tmf8829``: the 16 zones of zone row 0 (the zones the logged histograms are,
  docs/real_data.md) of frames 120, 141, 162 and 183 (fit) and of the other 22 frames of the
  log (held out), each a plane
  at the zone's reported distance seen by the preset's nearest macro-pixel (the importer);
- ``wisc_irf`` and ``wisc_unimodal``: face_scanning, free-running; the ``tlen-10000ps`` record
  (fit) and the other record lengths of the same IRF (held out).

Usage::

    PYTHONPATH=. python benchmarks/real_data_calibrate.py [--out DIR] [--only NAME,...]
    PYTHONPATH=. python benchmarks/real_data_calibrate.py --levels   # the presets' levels
    PYTHONPATH=. python benchmarks/real_data_calibrate.py --figures-only --out DIR

Candidates (``EFFECTS``, ``MAX_EFFECTS``): the catalogue effects that can answer each data
set's question (the TMF8820's tails and extra returns: ``timing_tail``, ``ghost``,
``stray_light``; the TMF8829's near object and crosstalk: ``stray_light``, ``ghost``,
``timing_tail``; the WISC second peak: ``ghost`` against ``timing_tail``); afterpulsing,
the dead-time model and the SST phase skew are left out to fit the machine (a phase skew
does not act on these architectures at all), and every file names at most one (the TMF8829's
two fixed-time returns, crosstalk and object, are one effect's, ``stray_light``, which the
selection cannot name twice).

Prints one JSON document (wall and CPU time of every command, the load average).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from spadscan import calibrate as cal  # noqa: E402
from spadscan.measurement import Measurement, read_measurement, write_measurement  # noqa: E402

DATA = ROOT / "data" / "real"
FIGURES = ROOT / "docs" / "figures"
RAYS = 20_000

TMF8820_FIT = tuple(range(0, 128, 16))  # 8 pyramid captures, 72 zone models
TMF8820_HELD = tuple(i for i in range(128) if i not in TMF8820_FIT)  # the other 120 pyramid ones
TMF8820_OTHER_SCENE = tuple(range(128))  # every tall_block capture, the pyramid's calibration
# 4 of the 26 frames of a stationary scene, spread over the log (the frames' histograms differ
# by their counting noise only); the other 22 held out, among them 111, 117 and 129, where
# zone (0, 8) reports the object (module notes)
TMF8829_FIT_FRAMES = (120, 141, 162, 183)
TMF8829_HELD_FRAMES = tuple(
    f for f in range(111, 190, 3) if f not in TMF8829_FIT_FRAMES and f != 114
)
WISC = "20190207_face_scanning_low_mu__free__"
EFFECTS = {  # the candidates that can answer the data set's question (module notes)
    "tmf8820": "timing_tail,ghost,stray_light",
    "tmf8829": "stray_light,ghost,timing_tail",
    "wisc_irf": "ghost,timing_tail",
    "wisc_unimodal": "ghost,timing_tail",
}
MAX_EFFECTS = {"tmf8820": "1", "tmf8829": "1", "wisc_irf": "1", "wisc_unimodal": "1"}


OTHER_SCENE = {"tmf8820": "tall_block_held.h5"}  # held out in another scene, same instrument
# frame 111 (held out): zone (0, 2) the brightest, (0, 8) reports the object at 0.26 m, (0, 14)
# the far wall
FIGURE_RUNS = {"tmf8829": tuple(f"frame_111_zone_r00_c{c:02d}" for c in (2, 8, 14))}

CLI = "import sys; from spadscan.cli import main; sys.exit(main())"


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def spadscan(*argv: str) -> dict[str, Any]:
    """Run one spadscan command; its wall and CPU time and the load average after it."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    c0, w0 = _cpu(), time.perf_counter()
    p = subprocess.run([sys.executable, "-c", CLI, *argv], env=env, capture_output=True, text=True)
    out = {
        "argv": ["spadscan", *argv],
        "returncode": p.returncode,
        "wall_s": time.perf_counter() - w0,
        "cpu_s": _cpu() - c0,
        "load_avg_1min": os.getloadavg()[0],
        "stdout": p.stdout.strip().splitlines()[-3:],
    }
    if p.returncode != 0:
        out["stderr"] = p.stderr.strip().splitlines()[-5:]
    return out


def subset(m: Measurement, runs: list[Any], path: Path) -> Path:
    """The runs as a measurement file of their own (same instrument, same folder for scenes)."""
    write_measurement(dataclasses.replace(m, runs=tuple(runs), path=None), path)
    return path


# ----------------------------------------------------------------------------- the splits
def prepare(out: Path, only: set[str]) -> tuple[dict[str, tuple[Path, Path]], list[Any]]:
    """Import every data set into ``out`` and write its fit and held-out files."""
    log: list[Any] = []
    files: dict[str, tuple[Path, Path]] = {}
    t = DATA / "tmf8820_lcspc"
    if "tmf8820" in only:
        full = out / "pyramid.h5"
        log.append(
            spadscan(
                "import",
                "tmf8820",
                str(t / "pyramid__pyramid.json"),
                "--mesh",
                str(t / "pyramid__pyramid2.stl"),
                "--out",
                str(full),
                "-q",
            )  # fmt: skip
        )
        m = read_measurement(full)
        files["tmf8820"] = (
            subset(m, [m.runs[i] for i in TMF8820_FIT], out / "pyramid_fit.h5"),
            subset(m, [m.runs[i] for i in TMF8820_HELD], out / "pyramid_held.h5"),
        )
        full = out / "tall_block.h5"
        log.append(
            spadscan(
                "import",
                "tmf8820",
                str(t / "tall_block__tall_block.json"),
                "--mesh",
                str(t / "tall_block__tall_block.stl"),
                "--out",
                str(full),
                "-q",
            )  # fmt: skip
        )
        m = read_measurement(full)
        subset(m, [m.runs[i] for i in TMF8820_OTHER_SCENE], out / OTHER_SCENE["tmf8820"])
    if "tmf8829" in only:
        full = out / "tmf8829.h5"
        log.append(
            spadscan(
                "import",
                "tmf8829",
                str(DATA / "tmf8829" / "tmf8829_log_1770799073.json.gz"),
                "--out",
                str(full),
                "-q",
            )  # fmt: skip
        )
        m = read_measurement(full)

        def zones(frames: tuple[int, ...]) -> list[Any]:
            return [r for r in m.runs if int(r.attrs["frame_number"]) in frames]

        fit_runs = zones(TMF8829_FIT_FRAMES)
        refl, amb = tmf8829_zone_levels(dataclasses.replace(m, runs=tuple(fit_runs)))

        def levelled(runs: list[Any]) -> list[Any]:
            out = []
            for r in runs:
                c = int(r.attrs["zone_column"])
                attrs = {
                    **r.attrs,
                    "reflectivity_source": "the zone's signal level on the fit frames "
                    "(benchmarks/real_data_calibrate.py: tmf8829_zone_levels)",
                    "ambient_source": "the zone's background level on the fit frames",
                }
                out.append(
                    dataclasses.replace(
                        r, reflectivity=refl[c], ambient_irradiance_w_m2=amb[c], attrs=attrs
                    )
                )
            return out

        files["tmf8829"] = (
            subset(m, levelled(fit_runs), out / "tmf8829_fit.h5"),
            subset(m, levelled(zones(TMF8829_HELD_FRAMES)), out / "tmf8829_held.h5"),
        )
    for name, kind in (("wisc_irf", "irf"), ("wisc_unimodal", "unimodal-irf")):
        if name not in only:
            continue
        npys = sorted((DATA / "wisc_irf").glob(f"{WISC}{kind}_*.npy"))
        full = out / f"{name}.h5"
        log.append(spadscan("import", "tcspc-irf", *map(str, npys), "--out", str(full), "-q"))
        m = read_measurement(full)
        fit_runs = [r for r in m.runs if r.name.endswith("tlen-10000ps")]
        held = [r for r in m.runs if not r.name.endswith("tlen-10000ps")]
        files[name] = (
            subset(m, fit_runs, out / f"{name}_fit.h5"),
            subset(m, held, out / f"{name}_held.h5"),
        )
    return files, log


def tmf8829_zone_levels(m: Measurement) -> tuple[dict[int, float], dict[int, float]]:
    """Each TMF8829 zone's reflectivity and ambient stand-ins, from its level on ``m``'s runs.

    The log's scene is undocumented: an oblique wall whose parts are lit and reflect
    differently (measured over modelled signal 1.3-5.2 and background 1.1-9.7 across zone
    row 0 at the preset's 0.5 and ambient). A fit of shapes needs the levels per zone, and the
    calibration's nuisances are shared by all runs, so each zone gets the reflectivity and
    ambient that match its signal (background-subtracted sum over bins 7-54, past the
    reference's crosstalk) and its background (median of bins 40-53), median over the
    frames of ``m``: reflectivity ``r_k = q_k / max q`` (``q_k`` the signal ratio; the
    common scale is ``s_sig``'s), ambient ``a_k`` such that the modelled background (which
    scales as ambient x reflectivity) matches. The held-out frames get the fit frames' values.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = cal.build_models(m, seed=0, rays=RAYS)
        nuis = dict.fromkeys(("s_sig", "s_bg"), 1.0) | {"t_off": 0.0}
        q: dict[int, list[float]] = {}
        g: dict[int, list[float]] = {}
        for mm in models:
            c = int(mm.run.attrs["zone_column"])
            h, mu = mm.counts.astype(np.float64), mm.expected(nuis)
            bh, bm = float(np.median(h[40:54])), float(np.median(mu[40:54]))
            q.setdefault(c, []).append(
                float(np.clip(h[7:55] - bh, 0, None).sum() / np.clip(mu[7:55] - bm, 0, None).sum())
            )
            g.setdefault(c, []).append(bh / bm)
    q_med = {c: float(np.median(v)) for c, v in q.items()}
    top = max(q_med.values())
    r0 = float(m.runs[0].reflectivity or 0.5)
    a0 = float(m.runs[0].ambient_irradiance_w_m2)
    refl = {c: v / top for c, v in q_med.items()}
    amb = {c: a0 * float(np.median(g[c])) * r0 / refl[c] for c in q_med}
    return refl, amb


# ----------------------------------------------------------------------------- judging
def fitted(doc: dict[str, Any]) -> tuple[dict[str, float], dict[str, float], list[Any]]:
    """Baseline nuisances, extended nuisances and effects from a ``calibration.json``."""
    base = {k: float(doc["baseline"]["nuisance"][k]) for k in cal.NUISANCES}
    params = dict(doc["extended"]["params"])
    nuisance = params.pop("nuisance")
    ext = {k: float(nuisance[k]) for k in cal.NUISANCES}
    effects = [(name, values) for name, values in params.items()]
    return base, ext, effects


def held_out(held: Path, doc: dict[str, Any]) -> tuple[dict[str, Any], list[Any]]:
    """The held-out runs under the training file's baseline and extended fits."""
    base, ext, effects = fitted(doc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = cal.build_models(read_measurement(held), seed=1, rays=RAYS)
        rows = []
        d_b = d_e = 0.0
        for m in models:
            mub = m.expected(base)
            mue = m.expected(ext, effects)
            db, de = cal.deviance(m, mub), cal.deviance(m, mue)
            d_b += db
            d_e += de
            rows.append((m, mub, mue, db, de))
    n_bins = sum(int(m.counts.size) for m in models)
    # the TMF8829's frames: where a zone reports the object, its plane is put there (the
    # importer) while its histogram's stronger return is the wall's
    by_frame: dict[int, list[float]] = {}
    for m, _mub, _mue, db, de in rows:
        if "frame_number" in m.run.attrs:
            acc = by_frame.setdefault(int(m.run.attrs["frame_number"]), [0.0, 0.0])
            acc[0] += db
            acc[1] += de
    return {
        "runs": len(models),
        "bins": n_bins,
        "statistic_baseline": d_b,
        "statistic_extended": d_e,
        "relative_gain": (d_b - d_e) / d_b if d_b > 0 else None,
        "peak_bin_error": peak_errors(rows),
        **({"statistic_by_frame_baseline_extended": by_frame} if by_frame else {}),
    }, rows


def subbin(h: np.ndarray) -> float:
    """The sub-bin position of a histogram's largest bin: a parabola through the log of the
    three bins around it (exact for a Gaussian peak; docs/real_data.md, Method)."""
    k = int(np.clip(np.argmax(h), 1, h.size - 2))
    a, b, c = np.log(np.maximum(np.asarray(h[k - 1 : k + 2], dtype=np.float64), 1e-12))
    den = a - 2 * b + c
    return float(k + (0.5 * (a - c) / den if den < 0 else 0.0))


SHAPE_BINS = 60
"""Bins of the shape statistic (bench_tmf8820_reproduction.py's: the reference at bin 14 and
every return of the TMF8820 captures)."""


def shape_distance(measured: np.ndarray, model: np.ndarray) -> float:
    """Total variation distance of two histograms' shapes, each less its own background.

    The reproduction's statistic (``bench_tmf8820_reproduction.shape_distance``): over the first
    ``SHAPE_BINS`` bins, each histogram less the median of its first 10 bins (clipped at 0) and
    normalised to unit sum; half the L1 distance, 0 the same shape, 1 disjoint. Here the model
    has a background of its own, so it is subtracted alike.
    """
    p, q = (
        np.clip(h[:SHAPE_BINS] - float(np.median(h[:10])), 0.0, None)
        for h in (np.asarray(measured, np.float64), np.asarray(model, np.float64))
    )
    if p.sum() <= 0 or q.sum() <= 0:
        return 1.0
    return float(0.5 * np.abs(p / p.sum() - q / q.sum()).sum())


def peak_errors(rows: list[Any]) -> dict[str, Any]:
    """Model - measured sub-bin position of each run's largest bin [bins], baseline and
    calibrated: the median and 90th percentile of its magnitude per macro-pixel (the
    TMF8820's zones: ``mpK`` is sensor zone ``TMF8820_ZONE_OF_MACRO[K]``) and over all; and
    the shape statistic (:func:`shape_distance`), its median per macro-pixel and over all."""
    err: dict[str, dict[int, list[float]]] = {"baseline": {}, "calibrated": {}}
    tv: dict[str, dict[int, list[float]]] = {"baseline": {}, "calibrated": {}}
    for m, mub, mue, _db, _de in rows:
        meas = subbin(m.counts)
        for kind, mu in (("baseline", mub), ("calibrated", mue)):
            err[kind].setdefault(int(m.macro), []).append(subbin(mu) - meas)
            tv[kind].setdefault(int(m.macro), []).append(shape_distance(m.counts, mu))
    out: dict[str, Any] = {}
    for kind, by in err.items():
        every = np.abs(np.concatenate([np.asarray(v) for v in by.values()]))
        shapes = np.concatenate([np.asarray(v) for v in tv[kind].values()])
        out[kind] = {
            "all": [float(np.median(every)), float(np.percentile(every, 90)), int(every.size)],
            "median_signed": float(np.median(np.concatenate([np.asarray(v) for v in by.values()]))),
            "per_macro_pixel_median_p90": {
                f"mp{k}": [float(np.median(np.abs(v))), float(np.percentile(np.abs(v), 90))]
                for k, v in sorted(by.items())
            },
            "shape_tv_median": float(np.median(shapes)),
            "shape_tv_per_macro_pixel_median": {
                f"mp{k}": float(np.median(v)) for k, v in sorted(tv[kind].items())
            },
        }
    return out


def figure(name: str, rows: list[Any], named: list[str], path: Path, n_panels: int = 3) -> None:
    """Measured vs baseline vs calibrated on held-out runs, normalised residuals below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the held-out models with the most signal (the zone or row that shows the most); the
    # TMF8829's named zones of one frame (FIGURE_RUNS: the brightest, the object's, a far one)
    by_name = {r[0].run.name: r for r in rows}
    pick = [by_name[n] for n in FIGURE_RUNS.get(name, ()) if n in by_name]
    if not pick:
        pick = sorted(rows, key=lambda r: -float(np.max(r[0].counts)))[:n_panels]
    fig, axes = plt.subplots(
        2, len(pick), figsize=(4.2 * len(pick), 5.0), sharex="col", height_ratios=(2, 1)
    )
    axes = np.asarray(axes).reshape(2, len(pick))
    for j, (m, mub, mue, db, de) in enumerate(pick):
        t_ns = 1e9 * (m.run.t0_s + (np.arange(m.counts.size) + 0.5) * m.run.bin_s)
        a0, a1 = axes[0, j], axes[1, j]
        a0.step(t_ns, m.counts, where="mid", color="k", lw=0.8, label="measured")
        a0.plot(t_ns, mub, color="tab:blue", lw=1.0, label=f"baseline (D={db:.3g})")
        label = "calibrated: " + (", ".join(named) or "nothing named") + f" (D={de:.3g})"
        a0.plot(t_ns, mue, color="tab:red", lw=1.0, ls="--", label=label)
        a0.set_title(m.run.name, fontsize=8)
        a0.legend(fontsize=6)
        a0.set_yscale("symlog", linthresh=max(1.0, float(np.median(np.abs(m.counts))) * 2))
        zb = cal.normalised_residuals(m, mub)
        ze = cal.normalised_residuals(m, mue)
        a1.plot(t_ns, zb, color="tab:blue", lw=0.7)
        a1.plot(t_ns, ze, color="tab:red", lw=0.7, ls="--")
        a1.axhline(0, color="k", lw=0.5)
        a1.set_xlabel("time after the pulse [ns]")
        if j == 0:
            a0.set_ylabel("counts" if m.run.counts_kind == "counts" else "processed value")
            a1.set_ylabel("(n - mu) / sqrt(V)")
    fig.suptitle(f"{name}: held-out runs, fitted on the other file", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def judge(name: str, held: Path, calib: Path) -> dict[str, Any]:
    doc = json.loads((calib / "calibration.json").read_text())
    summary, rows = held_out(held, doc)
    figure(name, rows, list(doc["named_cause"]), FIGURES / f"real_{name}.png")
    cands = {
        c["effect"]: {
            "delta_ic": c["delta_ic"],
            "params": c["params"],
            "param_errors": c["param_errors"],
        }
        for c in doc["candidates"]
    }
    return {
        "named_cause": doc["named_cause"],
        "baseline": {k: doc["baseline"][k] for k in ("statistic", "dof", "p_value")},
        "baseline_nuisance": doc["baseline"]["nuisance"],
        "extended_params": doc["extended"]["params"],
        "candidates_first_step": cands,
        "gain_in_training_file": doc["gain"],
        "held_out": summary,
    }


# ----------------------------------------------------------------------------- levels
def levels() -> dict[str, Any]:
    """What the presets' [inferred] levels come from: measured over rendered, per data set.

    Background: the median of a histogram's background bins over the model's at 1 W/m^2
    (the model's background is linear in the irradiance below pile-up); signal: the
    background-subtracted sum over the model's at the preset's power.
    """
    import tempfile

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        files, _ = prepare(Path(tmp), {"tmf8820", "tmf8829"})
        for name, bg_bins in (("tmf8820", slice(0, 10)), ("tmf8829", slice(40, 54))):
            m = read_measurement(files[name][0])
            m1 = dataclasses.replace(
                m, runs=tuple(dataclasses.replace(r, ambient_irradiance_w_m2=1.0) for r in m.runs)
            )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                models = cal.build_models(m1, seed=0, rays=RAYS)
                one = dict.fromkeys(("s_sig", "s_bg"), 1.0) | {"t_off": 0.0}
                zero = {**one, "s_bg": 0.0}
                rb, rs = [], []
                for mm in models:
                    h = mm.counts
                    bg = float(np.median(h[bg_bins]))
                    mu1 = mm.expected(one)
                    mu0 = mm.expected(zero)
                    rb.append(bg / max(float(np.median((mu1 - mu0)[bg_bins])), 1e-30))
                    rs.append(
                        float(np.clip(h - bg, 0, None).sum())
                        / max(float(np.clip(mu0 - np.median(mu0[bg_bins]), 0, None).sum()), 1e-30)
                    )
            out[name] = {
                "irradiance_for_the_background_w_m2_median": float(np.median(rb)),
                "irradiance_10_90": [float(v) for v in np.percentile(rb, [10, 90])],
                "signal_scale_median": float(np.median(rs)),
                "signal_scale_10_90": [float(v) for v in np.percentile(rs, [10, 90])],
                "models": len(models),
            }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/spadscan_real_data", help="work folder")
    ap.add_argument("--only", default=",".join(EFFECTS), help="data sets to run")
    ap.add_argument("--levels", action="store_true", help="print the presets' levels and stop")
    ap.add_argument("--figures-only", action="store_true", help="judge existing calibrations")
    ap.add_argument(
        "--no-predict",
        action="store_true",
        help="skip the `spadscan predict` commands (run them apart: each is a pass over the "
        "held-out files, ~4 min for the TMF8820's 248 captures on the 2-core machine)",
    )
    args = ap.parse_args()
    if args.levels:
        print(json.dumps(levels(), indent=1))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    only = {s for s in args.only.split(",") if s}
    files, log = prepare(out, only)
    result: dict[str, Any] = {"imports": log, "rays": RAYS}
    for name in sorted(files):
        fit_file, held_file = files[name]
        calib = out / name
        runs: dict[str, Any] = {}
        if not args.figures_only:
            runs["calibrate"] = spadscan(
                "calibrate",
                str(fit_file),
                "--out",
                str(calib),
                "--effects",
                EFFECTS[name],
                "--max-effects",
                MAX_EFFECTS[name],
                "--no-figures",
                "-q",
                "--seed",
                "0",  # fmt: skip
            )
        if not args.figures_only and not args.no_predict:
            runs["predict_baseline"] = spadscan(
                "predict",
                str(held_file),
                "--json",
                str(out / f"{name}_predict_baseline.json"),
                "-q",  # fmt: skip
            )
            runs["predict_calibrated"] = spadscan(
                "predict",
                str(held_file),
                "--config",
                str(calib / "calibrated.toml"),
                "--json",
                str(out / f"{name}_predict_calibrated.json"),
                "-q",  # fmt: skip
            )
        other = out / OTHER_SCENE[name] if name in OTHER_SCENE else None
        if other is not None and not args.figures_only and not args.no_predict:
            for kind, extra in (
                ("baseline", []),
                ("calibrated", ["--config", str(calib / "calibrated.toml")]),
            ):
                runs[f"predict_other_scene_{kind}"] = spadscan(
                    "predict", str(other), *extra, "--json",
                    str(out / f"{name}_other_scene_predict_{kind}.json"), "-q",
                )  # fmt: skip
        res: dict[str, Any] = {"commands": runs}
        if (calib / "calibration.json").is_file():
            res.update(judge(name, held_file, calib))
            if other is not None:
                doc = json.loads((calib / "calibration.json").read_text())
                res["held_out_other_scene"] = held_out(other, doc)[0]
                for kind in ("baseline", "calibrated"):
                    p = out / f"{name}_other_scene_predict_{kind}.json"
                    if p.is_file():
                        res[f"predict_other_scene_{kind}_total"] = json.loads(p.read_text())[
                            "total"
                        ]
            for kind in ("baseline", "calibrated"):
                p = out / f"{name}_predict_{kind}.json"
                if p.is_file():
                    res[f"predict_{kind}_total"] = json.loads(p.read_text())["total"]
        result[name] = res
        print(json.dumps({name: res}, default=str), file=sys.stderr, flush=True)
    print(json.dumps(result, indent=1, default=str))


if __name__ == "__main__":
    main()
