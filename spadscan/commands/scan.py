"""Scan a scene with the automotive system and compare the four TDC architectures (Fig. 8).

Every scan position goes through ``raycast`` (line laser and receiver column
turned to the column's azimuth), ``optics``, the SPAD Monte-Carlo and the same
avalanches into ``first_photon``, ``coincidence``, ``multi_event`` and the
paper's ``sst``; each histogram gives a range by CMM. Writes into ``--out``:
``frame.exr`` (truth and every architecture's range, intensity and validity),
``points_<arch>.ply``, ``preview.png``, ``metrics.json`` and, with
``--save-histograms``, ``histograms.h5``. An interrupted scan rerun with the
same arguments resumes from the columns it finished.
"""

from __future__ import annotations

import argparse
import sys

from spadbase.errors import ConfigError
from spadscan.commands._common import config_from_args

HELP = "scan a scene (street, lab, a mesh or a Virtual KITTI frame): depth maps of all four TDCs"
DEFAULT_PRESET = "automotive"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scene",
        default=None,
        metavar="street|lab|PATH",
        help="built-in scene, a scene TOML / mesh file, or a Virtual KITTI folder "
        "[street for the automotive preset, lab for the lab preset]",
    )
    p.add_argument("--out", default="out", metavar="DIR", help="output folder [out]")
    p.add_argument(
        "--save-histograms",
        action="store_true",
        help="also write the histogram cube of every architecture (histograms.h5)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed [0]")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes over the columns [one per core]; the frame does not depend on it",
    )
    p.add_argument("--no-preview", action="store_true", help="skip preview.png")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary")


def _default_scene(args: argparse.Namespace) -> str:
    if args.scene is not None:
        return args.scene
    return "lab" if args.preset == "lab" else "street"


def summary_lines(metrics: dict) -> list[str]:
    """The printed table: one line per architecture."""
    lines = [
        f"{'architecture':<14}{'within 15 cm':>14}{'valid':>9}{'bias [m]':>11}{'rmse [m]':>11}"
    ]
    for name, m in metrics["architectures"].items():

        def fmt(v: object, spec: str) -> str:
            # a missing figure keeps its column: "-" at the number's width
            width = int(spec.split(".")[0])
            return format(v, spec) if isinstance(v, int | float) else "-".rjust(width)

        lines.append(
            f"{name:<14}{fmt(m['within_15cm_fraction'], '14.3f')}"
            f"{fmt(m['valid_fraction'], '9.3f')}{fmt(m['bias_m'], '11.3f')}"
            f"{fmt(m['rmse_m'], '11.3f')}"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    from spadscan.pipeline import ScanInterrupted, run_scan

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers} must be >= 1")
    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed} must be >= 0")
    config = config_from_args(args)
    try:
        result = run_scan(
            config,
            _default_scene(args),
            out_dir=args.out,
            seed=args.seed,
            save_histograms=args.save_histograms,
            workers=args.workers,
            progress=not args.quiet,
            preview=not args.no_preview,
        )
    except (KeyboardInterrupt, ScanInterrupted):
        print(
            f"spadscan: interrupted; finished columns are kept in {args.out}/columns "
            "(a previous frame there is untouched): rerun the same command to resume",
            file=sys.stderr,
        )
        return 130
    if not args.quiet:
        m = result.metrics
        print(
            f"{m['scene']}: {m['frame_shape'][1]} x {m['frame_shape'][0]} positions, "
            f"{m['cycles_per_position']} cycles each, {m['avalanches']:,} avalanches, "
            f"{m['elapsed_s']:.2f} s, peak {m['peak_memory_mb']:.0f} MB"
            + (f", {result.resumed_columns} columns resumed" if result.resumed_columns else "")
        )
        print("\n".join(summary_lines(m)))
        print(f"wrote {result.out_dir}/frame.exr, points_*.ply, preview.png, metrics.json")
    return 0
