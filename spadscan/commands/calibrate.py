"""Calibrate the model against a measurement file: baseline, named cause, extended model, gain.

Fits the three nuisances (signal-efficiency scale, background scale, time offset)
jointly over all runs, reports the goodness of fit and where the residuals sit,
fits every effect of the catalogue on top, names the significant ones (forward
selection up to ``--max-effects``), writes the extended model as
``DIR/calibrated.toml`` and measures its gain on held-out runs.
docs/calibration.md.
"""

from __future__ import annotations

import argparse
import sys

from spadbase.errors import ConfigError
from spadscan.commands._common import to_jsonable, write_json

HELP = "fit the model to a measurement file: name the cause of the residuals, write calibrated.toml"
DEFAULT_PRESET = "lab"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.h5", help="measurement file (docs/measurement.md)")
    p.add_argument(
        "--out", default="calibration", metavar="DIR", help="output folder [calibration]"
    )
    p.add_argument("--json", metavar="PATH|-", help="write the result as JSON (- for stdout)")
    p.add_argument(
        "--max-effects", type=int, default=2, metavar="N", help="effects named at most [2]"
    )
    p.add_argument(
        "--holdout",
        default="leave-one-run-out",
        metavar="leave-one-run-out|RUN,...",
        help="held-out runs for the gain [leave-one-run-out]",
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        metavar="DIC",
        help="delta BIC a candidate must exceed to be named [measured on null files: "
        "spadscan.calibrate.DEFAULT_THRESHOLD]",
    )
    p.add_argument(
        "--effects",
        default="all",
        metavar="NAME,...",
        help="catalogue effects to try [all: afterpulsing, timing_tail, stray_light, ghost, "
        "tdc_phase_skew, dead_time_model]",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the traces [0]")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="processes for the fits [2 where two cores exist]; the result does not depend on it",
    )
    p.add_argument("--no-figures", action="store_true", help="no per-run figures")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spadscan import calibrate as cal
    from spadscan.measurement import read_measurement
    from spadscan.outputs import atomic_path
    from spadscan.outputs.folder import FolderLock
    from spadscan.pipeline import check_out_dir

    if args.max_effects < 0:
        raise ConfigError(f"--max-effects {args.max_effects} must be >= 0")
    if getattr(args, "preset_given", False) or args.configs or args.sets:
        raise ConfigError(
            "--preset/--config/--set: calibrate takes the instrument from the file's /instrument"
        )
    effects = (
        tuple(cal.CANDIDATES)
        if args.effects == "all"
        else tuple(e.strip() for e in args.effects.split(",") if e.strip())
    )
    for e in effects:
        if e not in cal.CANDIDATES:
            raise ConfigError(f"--effects {e}: unknown; valid: {', '.join(cal.CANDIDATES)}")
    threshold = cal.DEFAULT_THRESHOLD if args.threshold is None else float(args.threshold)
    import math

    if not math.isfinite(threshold):
        raise ConfigError(f"--threshold {args.threshold}: must be a finite number")
    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed} must be >= 0")
    from spadscan.calibrate_fit import default_workers, one_blas_thread

    workers = default_workers() if args.workers is None else int(args.workers)
    if workers < 1:
        raise ConfigError(f"--workers {args.workers} must be >= 1")
    out = check_out_dir(args.out)
    with FolderLock(out):
        measurement = read_measurement(args.file)
        if args.holdout != "leave-one-run-out":
            names = {r.name for r in measurement.runs}
            for n in (s.strip() for s in args.holdout.split(",")):
                if n not in names:
                    raise ConfigError(f"--holdout: no run {n!r} in {args.file}")
        import time
        import warnings

        from spadscan.progress import progress_bar

        t_start = time.perf_counter()
        with warnings.catch_warnings(), one_blas_thread():  # the models' algebra too
            warnings.simplefilter("ignore")
            models = cal.build_models(measurement, seed=args.seed)
            total = cal.stage_count(len(effects), args.max_effects)
            bar = progress_bar(total, enabled=not args.quiet, unit="fits", desc="calibrate")
            with bar:
                result = cal.calibrate(
                    models,
                    max_effects=args.max_effects,
                    holdout=args.holdout,
                    threshold=threshold,
                    candidates=effects,
                    progress=bar.update,
                    workers=workers,
                )
                bar.update(total - bar.n)  # selection may stop early: the bar ends full
        elapsed = time.perf_counter() - t_start
        config_path = out / "calibrated.toml"
        with atomic_path(config_path) as tmp:
            Path(tmp).write_text(cal.calibrated_toml(measurement, result.extended))
        doc = to_jsonable(result.to_dict(str(config_path)))
        if not args.no_figures:
            from spadscan.calibrate_report import plot_runs

            plot_runs(models, result, out / "figures")
        from spadscan.calibrate_report import report_markdown

        with atomic_path(out / "report.md") as tmp:
            Path(tmp).write_text(report_markdown(measurement, models, result, doc, elapsed))
        write_json(doc, str(out / "calibration.json"))
        if args.json:
            write_json(doc, args.json)
        if not args.quiet:
            named = ", ".join(result.named) or "none (the data agree with the model)"
            print(
                f"calibrate: {len(models)} runs in {elapsed:.1f} s; named cause: {named}; "
                f"wrote {config_path}, {out / 'report.md'}",
                file=sys.stderr if args.json == "-" else sys.stdout,
            )
    return 0
