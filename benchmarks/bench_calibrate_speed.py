"""Issue 12's speed goal: ``calibrate`` on a 10-run, 333-bin file within 60 s on 2 cores.

Synthesises the file once (10 000 cycles, the whole 83.25 ns cycle as the window: 333
bins of 250 ps, a 3 ns / 0.3 ghost injected), then runs ``spadscan.calibrate.calibrate``
with every candidate and ``--max-effects 2`` as the CLI does, and prints JSON: wall and
CPU time (this process and its worker processes, ``resource.getrusage``), the load
average before and after, model evaluations per fit, the named cause and the ghost's
parameters. ``--case``:

- ``first_photon`` (default): black 10 % plane at 1.5-5 m in five steps, dark and room
  light, ``first_photon``;
- ``multi_event``: white 99 % and black 10 % planes at 1.5-5 m in five steps under room
  light, ``multi_event`` (the converter beyond first order, ``expected._kernels.
  multi_event_rate``: its pair factors and freeness recursion).

    python benchmarks/bench_calibrate_speed.py [--case multi_event] [--workers 2]
        [--file F.h5] [--keep F.h5]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import sys
import tempfile
import time
import warnings
from pathlib import Path

PLANS = {
    "first_photon": """
cycles = 10000
architecture = "first_photon"
[grid]
distances_m = [1.5, 2.375, 3.25, 4.125, 5.0]
targets = { black = 0.10 }
ambients_w_m2 = { dark = 0.0, room = 1.6 }
""",
    "multi_event": """
cycles = 10000
architecture = "multi_event"
[grid]
distances_m = [1.5, 2.375, 3.25, 4.125, 5.0]
targets = { white = 0.99, black = 0.10 }
ambients_w_m2 = { room = 1.6 }
""",
}


def _cpu() -> tuple[float, float]:
    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime


def main() -> int:
    from spadscan import calibrate as cal
    from spadscan import calibrate_fit
    from spadscan.cli import main as cli
    from spadscan.measurement import read_measurement

    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=sorted(PLANS), default="first_photon")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--file", default=None, help="use this file instead of synthesising one")
    ap.add_argument("--keep", default=None, help="write the synthesised file here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = Path(args.file or args.keep or Path(d) / "ten.h5")
        if not args.file:
            plan = Path(d) / "plan.toml"
            plan.write_text(PLANS[args.case])
            rc = cli(["synth-measurement", "--plan", str(plan), "--set", "tdc.window_s=83.25e-9",
                      "--inject", "ghost:delay_s=3e-9,ratio=0.3", "--seed", "5",
                      "--out", str(path), "-q"])  # fmt: skip
            if rc:
                return rc
        measurement = read_measurement(path)
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        c0 = _cpu()
        # one BLAS thread around build_models and calibrate, as the CLI does
        # (calibrate_fit.one_blas_thread; absent on a tree before it: no limit there)
        limit = getattr(calibrate_fit, "one_blas_thread", contextlib.nullcontext)
        with warnings.catch_warnings(), limit():
            warnings.simplefilter("ignore")
            models = cal.build_models(measurement, seed=0)
            t_build = time.perf_counter() - t0
            r = cal.calibrate(models, max_effects=2, workers=args.workers)
        wall = time.perf_counter() - t0
        c1 = _cpu()
        ghost = next((c for c in r.candidates if c.effect == "ghost"), None)
        print(json.dumps({
            "case": None if args.file else args.case,
            "runs": len(models),
            "bins": int(measurement.runs[0].histogram.shape[-1]),
            "workers": args.workers,
            "one_blas_thread": hasattr(calibrate_fit, "one_blas_thread"),
            "wall_s": round(wall, 1),
            "build_models_wall_s": round(t_build, 1),
            "cpu_self_s": round(c1[0] - c0[0], 1),
            "cpu_workers_s": round(c1[1] - c0[1], 1),
            "load_before": load0,
            "load_after": os.getloadavg(),
            "evaluations": {"baseline": r.baseline.calls,
                            **{c.effect: c.fit.calls for c in r.candidates}},
            "named": list(r.named),
            "ghost": None if ghost is None else {"params": ghost.params,
                                                 "errors": ghost.param_errors},
            "relative_gain": r.gain["relative_gain"],
        }, indent=1, default=str))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
