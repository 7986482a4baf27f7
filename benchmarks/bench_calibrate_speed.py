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
        [--file F.h5] [--keep F.h5] [--stages]

``--stages``: where the time goes, as a timeline. The stages of ``calibrate`` (baseline
fit, goodness of fit, residual structure, detection limits, each candidate's screen and
each joint refit, the held-out gain) are wrapped; each record is the stage, its wall
interval, the CPU time of the thread that ran it (``time.thread_time``) and the model
points it evaluated. With ``--workers 1`` that CPU is the stage's whole cost; with
workers the evaluations run in the worker processes (the fits of a step in threads of
this process, ``calibrate_fit.map_fits``), so the thread's CPU is the steering only.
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


_STAGES = (
    "fit",
    "gof",
    "residual_structure",
    "detection_limits",
    "fit_candidate",
    "refit_variant",
    "refine_sst",
    "held_out_gain",
)


def _record_stages(log: Path) -> None:
    """Wrap the stages of ``calibrate`` (module ``spadscan.calibrate``) to append one JSON
    line each to ``log``: pid, stage, effect, wall start and end, CPU, evaluations."""
    import functools
    import threading

    from spadscan import calibrate as cal
    from spadscan import calibrate_fit

    local = threading.local()  # the fits of one step run in threads (calibrate_fit.map_fits)
    lock = threading.Lock()
    original_many = calibrate_fit.Evaluator.many

    def counted(self: object, effects: object, points: list[object], *a: object) -> object:
        local.evaluations = getattr(local, "evaluations", 0) + len(points)
        return original_many(self, effects, points, *a)  # type: ignore[arg-type]

    calibrate_fit.Evaluator.many = counted  # type: ignore[assignment,method-assign]

    def wrap(name: str) -> None:
        original = getattr(cal, name)

        @functools.wraps(original)
        def timed(*a: object, **k: object) -> object:
            local.depth = getattr(local, "depth", 0) + 1
            e0 = getattr(local, "evaluations", 0)
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return original(*a, **k)
            finally:
                local.depth -= 1
                effect = None
                if name == "fit_candidate":
                    effect = a[0]
                elif name == "refit_variant":
                    effs = a[3]
                    e = effs[-1]  # type: ignore[index]
                    effect = e[0] + (f"/{e[1]['model']}" if "model" in e[1] else "")
                    effect += " (held)" if e[1].get("held") else ""
                if local.depth == 0 or name in ("fit_candidate", "refit_variant"):
                    with lock, log.open("a") as fh:
                        fh.write(json.dumps({
                            "pid": os.getpid(), "stage": name, "effect": effect,
                            "t0": t0, "t1": time.perf_counter(),
                            "cpu": time.thread_time() - c0,
                            "evals": getattr(local, "evaluations", 0) - e0,
                        }) + "\n")  # fmt: skip

        setattr(cal, name, timed)

    for n in _STAGES:
        wrap(n)


def _stage_summary(log: Path, t_start: float) -> dict[str, object]:
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    return {
        "stages": [
            {
                "stage": r["stage"] + ("" if r["effect"] is None else f" {r['effect']}"),
                "start_s": round(r["t0"] - t_start, 2),
                "wall_s": round(r["t1"] - r["t0"], 2),
                "thread_cpu_s": round(r["cpu"], 2),
                "evaluations": r["evals"],
            }
            for r in sorted(rows, key=lambda r: r["t0"])
        ]
    }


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
    ap.add_argument("--stages", action="store_true", help="print where the time goes")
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
        log = Path(d) / "stages.jsonl"
        if args.stages:
            _record_stages(log)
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
            **(_stage_summary(log, t0) if args.stages else {}),
        }, indent=1, default=str))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
