"""Check a model on measurements it was not fitted on: expected histograms, nothing refitted.

The expected histogram of every run of FILE.h5 under the file's instrument
layered with ``--config`` (e.g. ``calibrated.toml`` of ``spadscan calibrate``),
against the measured one: statistic, dof and p-value per run and in total, the
peak bins and the CMM range bias. docs/calibration.md.
"""

from __future__ import annotations

import argparse

from spadbase.errors import ConfigError
from spadscan.commands._common import to_jsonable, write_json

HELP = "the expected histograms of a measurement file under a config, against the measured ones"
DEFAULT_PRESET = "lab"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.h5", help="measurement file (docs/measurement.md)")
    p.add_argument("--json", metavar="PATH|-", help="write the result as JSON (- for stdout)")
    p.add_argument("--plot", metavar="PATH.png", help="measured vs predicted, one panel per run")
    p.add_argument("--seed", type=int, default=0, help="seed of the traces [0]")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")


def run(args: argparse.Namespace) -> int:
    import warnings

    from spadscan import calibrate as cal
    from spadscan.calibrate_fit import one_blas_thread
    from spadscan.measurement import read_measurement

    if getattr(args, "preset_given", False) or args.sets:
        raise ConfigError("--preset/--set: predict takes the instrument from the file and --config")
    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed} must be >= 0")
    measurement = read_measurement(args.file)
    if args.configs:
        measurement = cal.with_configs(measurement, args.configs)
    with warnings.catch_warnings(), one_blas_thread():  # docs/calibration.md, Speed
        warnings.simplefilter("ignore")
        models = cal.build_models(measurement, seed=args.seed)
        doc = to_jsonable(cal.predict(measurement, models))
    if args.plot:
        from spadscan.calibrate_report import plot_predict

        plot_predict(models, args.plot)
    if args.json:
        write_json(doc, args.json)
    if not args.quiet and args.json != "-":
        t = doc["total"]
        print(
            f"predict: {len(models)} runs, statistic {t['statistic']:.1f} / {t['dof']} dof, "
            f"p = {t['p_value']:.3g}"
        )
    return 0
