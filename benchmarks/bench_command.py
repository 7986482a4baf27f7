"""What a user meets: the whole ``spadscan scan`` command, cold and warm, and its parts.

Prints one JSON document (issue 15). Every figure is named for what it is:

- ``scan_cold_s``: wall time of ``spadscan scan --out TMP -q`` (default frame,
  all outputs) with an empty numba cache (``NUMBA_CACHE_DIR`` pointed at a new
  temporary folder, so nobody's cache is deleted): what the first run after
  ``pip install -e .`` costs, compilation included.
- ``compile_then_scan`` (with ``--fresh-install``): the README's install line
  after ``pip install -e .`` on another empty cache: ``spadscan compile``
  (wall and CPU), then the first ``spadscan scan``, and the numba cache
  entries that scan added (0: it compiled nothing).
- ``scan_warm_s``: the same command with that cache filled (min of N runs),
  beside what its ``metrics.json`` says: ``frame_columns_s`` (the simulation
  of every column: trace, flux, SPAD Monte-Carlo, four TDCs, depth),
  ``run_scan_s`` (``metrics.elapsed_s``: scene, columns, files),
  ``run_scan_outside_columns_s`` (its part beside the columns: scene, context,
  column store, files) and ``before_run_scan_s`` (the rest: interpreter,
  imports, parser, config); the command's wall minus ``frame_columns_s`` is
  what is not the columns.
- ``writers_s``: each output writer timed alone on the default frame (EXR,
  each PLY, preview, metrics JSON), in one warm process.
- ``import``: ``python -X importtime -c "import spadscan.cli"`` and, for a whole
  warm ``spadscan scan``, the import time per top-level package it loads.
- ``compile_one_column`` (with ``--compile-profile``): one column of the default
  scan in one process on another empty cache: CPU seconds of numba's
  compilation per entry kernel (``numba.core.event``'s compile events; the
  helpers a kernel calls are inside its figure) and of the column in all; and
  where they go: each compiled (function, signature) by its own seconds (the
  compilations it started taken out; ``numba.*`` are numba's implementations of
  numpy functions and builtins), numba's passes and LLVM net of what nests in
  them, and the garbage collector's seconds.
- ``cli_rates``: the rates ``spadscan spad`` (5e7 cps on 4 x 4 SPADs) and
  ``spadscan power-ratio`` print, warm, beside the kernel benchmarks
  (``bench_detector.py``, ``bench_raytrace.py``) with ``--kernel-benchmarks``.
  Measured the same way on the same workload: the median over ``--repeat``
  runs of what ``spad`` prints, wall and per CPU-s, beside
  ``bench_detector.py --rows 4 --cols 4 --cycles 1000 --flux-cps 5e7``'s
  median, and ``spad`` on the benchmark's own workload (the automotive
  column: 120 x 4 SPADs, 100 cycles, its 10 klux rate) beside its default run.

The machine may be shared: every timed figure is the minimum of ``--repeat``
runs and ``load_average`` is recorded before and after.

    python benchmarks/bench_command.py [--repeat 3] [--no-cold] [--fresh-install]
        [--kernel-benchmarks] [--compile-profile]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# spadscan spad --flux-cps 5e7's workload, as bench_detector.py's options
_SPAD_WORKLOAD = ("--rows", "4", "--cols", "4", "--cycles", "1000", "--flux-cps", "5e7")
# the program as pyproject's console script runs it (spadscan.cli.entry: main, then os._exit)
CLI = [sys.executable, "-c", "from spadscan.cli import entry; entry()"]

_WRITERS = r"""
import json, sys, tempfile, time
from pathlib import Path
from spadscan.config import load_config, resolve_config
from spadscan.pipeline import run_scan, _metrics_document, max_range_m, TOLERANCE_M
config = resolve_config(load_config("automotive", None, []))
r = run_scan(config, "street", out_dir=None, seed=0, progress=False)
frame = r.frame
t = {}
with tempfile.TemporaryDirectory() as out:
    out = Path(out)
    t0 = time.perf_counter()
    from spadscan.outputs import write_frame_exr, write_points_ply, write_preview
    from spadscan.outputs.jsonfile import write_json
    t["import_writers"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_frame_exr(out / "frame.exr", frame.channels())
    t["exr"] = time.perf_counter() - t0
    points = {}
    t["ply"] = 0.0
    for a in frame.architectures:
        t0 = time.perf_counter()
        xyz, intensity = frame.points(a)
        write_points_ply(out / f"points_{a}.ply", xyz, intensity)
        t["ply"] += time.perf_counter() - t0
        points[a] = (xyz, intensity)
    estimates = {a: (frame.range_m[a], frame.valid[a], frame.intensity[a])
                 for a in frame.architectures}
    t0 = time.perf_counter()
    write_preview(out / "preview.png", frame.truth["range_m"], estimates,
                  {"truth": frame.truth_points(), **points}, max_range_m=max_range_m(config),
                  tolerance_m=TOLERANCE_M, title="street", fov_deg=(config.scan.fov_x_deg,
                  config.scan.fov_y_deg))
    t["preview"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_json(r.metrics, str(out / "metrics.json"))
    t["metrics_json"] = time.perf_counter() - t0
print(json.dumps(t))
"""


# One column of the default scan in one process on an empty cache: the CPU seconds of
# numba's compilation of each entry kernel (its helpers included), from numba's
# "numba:compile" events (numba.core.event), and the column's CPU seconds in all; then
# where they go: each compiled (function, signature) by its own time (its callees'
# compilations taken out), numba's passes and LLVM (the "numba:run_pass" and
# "numba:llvm_lock" events, each net of what nests in it), and the garbage collector
# (gc.callbacks), at the program's threshold (spadscan.cli.collect_less).
_COMPILE = r"""
import gc, json, os, sys, time
import numba.core.event as ev
from spadscan.cli import collect_less
collect_less()
rec, stack = {}, []
own, kind, nest = {}, {}, []  # own time per (function, signature); per pass / LLVM
class Timer(ev.Listener):
    def on_start(self, event):
        stack.append(time.process_time())
    def on_end(self, event):
        c0 = stack.pop()
        if not stack:  # an entry kernel: the helpers it compiles are inside its time
            d = event.data["dispatcher"].py_func
            name = f"{d.__module__}.{d.__name__}"
            rec[name] = rec.get(name, 0.0) + time.process_time() - c0
class Net(ev.Listener):  # every event net of the events nested in it
    def __init__(self, what):
        self.what = what
    def on_start(self, event):
        if self.what == "compile":
            f = event.data["dispatcher"].py_func
            key = f"{f.__module__}.{f.__qualname__}{tuple(map(str, event.data['args']))}"
        elif self.what == "pass":
            key = event.data["name"].split(" [")[0]
        else:
            key = "LLVM (llvmlite calls)"
        nest.append([self.what, key, time.process_time(), 0.0])
    def on_end(self, event):
        what, key, c0, inner = nest.pop()
        dt = time.process_time() - c0
        net = dt - inner
        if what == "compile":
            fn = key
        else:  # a pass or LLVM: its net time, and the function compiling now owns it
            kind[key] = kind.get(key, 0.0) + net
            fn = next((n[1] for n in reversed(nest) if n[0] == "compile"), None)
        if fn is not None:
            own[fn] = own.get(fn, 0.0) + net
        if nest:
            nest[-1][3] += dt
gc_cpu, gc0 = [0.0], [0.0]
def _gc(phase, info):
    if phase == "start":
        gc0[0] = time.process_time()
    else:
        gc_cpu[0] += time.process_time() - gc0[0]
gc.callbacks.append(_gc)
ev.register("numba:compile", Timer())
for what, event in (("compile", "numba:compile"), ("pass", "numba:run_pass"),
                    ("llvm", "numba:llvm_lock")):
    ev.register(event, Net(what))
c0, w0, load0 = time.process_time(), time.perf_counter(), os.getloadavg()[0]
from spadscan.config import load_config, resolve_config
from spadscan.scenes import load_scene
from spadscan import scan as S
config = resolve_config(load_config("automotive", None, []))
ctx = S.ScanContext.build(config, load_scene("street", threads=1))
c1 = time.process_time()
S.simulate_column(ctx, 96, S.column_seeds(0, ctx.plan.n_cols)[96])
c2 = time.process_time()
top = lambda d, n: {k: round(v, 3) for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:n]}
numba_own = sum(v for k, v in own.items() if k.startswith("numba."))
print(json.dumps({
    "imports_setup_cpu_s": c1 - c0, "column_cpu_s": c2 - c1, "total_cpu_s": c2 - c0,
    "total_wall_s": time.perf_counter() - w0, "load_average": [load0, os.getloadavg()[0]],
    "compile_cpu_s_sum": sum(rec.values()),
    "compile_cpu_s": {k: round(v, 3) for k, v in sorted(rec.items(), key=lambda kv: -kv[1])},
    "compiled_signatures": len(own),
    "numba_own_implementations_cpu_s": numba_own,
    "gc_cpu_s": gc_cpu[0],
    "by_pass_net_cpu_s": top(kind, 8),
    "by_signature_own_cpu_s": top(own, 25),
}))
"""


def _env(cache_dir: str | None) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if "PYTHONPATH" in env else "")
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    return env


def _timed(cmd: list[str], env: dict[str, str]) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, proc


def _cpu_s() -> float:
    """User + system CPU time of the finished child processes so far [s]."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _scan(cache: str, extra: list[str] | None = None) -> dict:
    with tempfile.TemporaryDirectory() as out:
        cpu0 = _cpu_s()
        wall, proc = _timed([*CLI, "scan", "--out", out, "-q", *(extra or [])], _env(cache))
        cpu = _cpu_s() - cpu0
        m = json.loads((Path(out) / "metrics.json").read_text())
    return {
        "command_wall_s": wall,
        # CPU of the command and its workers: what the load of other users does not inflate
        "command_cpu_s": cpu,
        "run_scan_s": m["elapsed_s"],
        "frame_columns_s": m["columns_elapsed_s"],
        # run_scan outside the columns: scene, context, column store, the files
        "run_scan_outside_columns_s": m["elapsed_s"] - m["columns_elapsed_s"],
        "before_run_scan_s": wall - m["elapsed_s"],
        "load_average_1min": os.getloadavg()[0],
        "avalanches": m["avalanches"],
        "stderr": proc.stderr.strip().splitlines()[-3:],
    }


def _cache_entries(cache: str) -> int:
    """Compiled signatures in numba's cache folder (index entries of every kernel)."""
    import pickle

    n = 0
    for index in Path(cache).rglob("*.nbi"):
        with open(index, "rb") as f:
            pickle.load(f)  # numba's version
            _stamp, overloads = pickle.loads(f.read())
        n += len(overloads)
    return n


def _fresh_install() -> dict:
    """``spadscan compile`` then ``spadscan scan`` on an empty cache (the README's line)."""
    cache = tempfile.mkdtemp(prefix="spadscan-numba-")
    try:
        load0 = os.getloadavg()[0]
        cpu0 = _cpu_s()
        wall, proc = _timed([*CLI, "compile"], _env(cache))
        doc = {
            "compile_wall_s": wall,
            "compile_cpu_s": _cpu_s() - cpu0,
            "compile_said": proc.stdout.strip().splitlines(),
            "cache_entries_after_compile": _cache_entries(cache),
        }
        doc["first_scan"] = _scan(cache)
        doc["cache_entries_added_by_first_scan"] = (
            _cache_entries(cache) - doc["cache_entries_after_compile"]
        )
        doc["load_average"] = [load0, os.getloadavg()[0]]
        return doc
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def _importtime(cmd: list[str], env: dict[str, str]) -> dict[str, float]:
    """Per top-level package: the sum of its modules' own import times [s]."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", *cmd[1:]], env=env, capture_output=True, text=True
    )
    per: dict[str, float] = {}
    for line in proc.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|\s*(\S+)", line)
        if m:
            top = m.group(3).split(".")[0]
            per[top] = per.get(top, 0.0) + int(m.group(1)) * 1e-6
    return dict(sorted(per.items(), key=lambda kv: -kv[1]))


def _python_json(args: list[str], cache: str) -> dict:
    """A Python child's result: the JSON document on the last line of its stdout."""
    proc = subprocess.run(
        [sys.executable, *args], env=_env(cache), capture_output=True, text=True, check=True
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _cli_json(cache: str, args: list[str]) -> dict:
    _wall, proc = _timed([*CLI, *args, "--json", "-"], _env(cache))
    return json.loads(proc.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="warm runs of each figure (min) [3]")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold (empty cache) run")
    ap.add_argument(
        "--kernel-benchmarks",
        action="store_true",
        help="also run bench_detector.py and bench_raytrace.py for the rates the CLIs are held to",
    )
    ap.add_argument(
        "--fresh-install",
        action="store_true",
        help="also spadscan compile, then the first scan, on another empty cache",
    )
    ap.add_argument(
        "--compile-profile",
        action="store_true",
        help="also compile one column in one process on another empty cache: CPU per kernel",
    )
    args = ap.parse_args()
    n = max(1, args.repeat)
    doc: dict = {
        "machine_cores": len(os.sched_getaffinity(0)),
        "load_average_before": list(os.getloadavg()),
    }
    if args.compile_profile:
        fresh = tempfile.mkdtemp(prefix="spadscan-numba-")
        try:
            doc["compile_one_column"] = _python_json(["-c", _COMPILE], fresh)
        finally:
            shutil.rmtree(fresh, ignore_errors=True)
    if args.fresh_install:
        doc["compile_then_scan"] = _fresh_install()
    cache = tempfile.mkdtemp(prefix="spadscan-numba-")
    try:
        if not args.no_cold:
            doc["scan_cold"] = _scan(cache)  # the first run: empty cache
        else:
            _scan(cache, ["--set", "scan.fov_x_deg=2", "--no-preview"])
        warm = [_scan(cache) for _ in range(n)]
        best = min(warm, key=lambda r: r["command_wall_s"])
        doc["scan_warm"] = best
        doc["scan_warm_command_wall_s_all_runs"] = [r["command_wall_s"] for r in warm]
        runs = [_python_json(["-c", _WRITERS], cache) for _ in range(n)]
        doc["writers_s"] = {k: min(r[k] for r in runs) for k in runs[0]}
        imp = [
            _importtime([sys.executable, "-c", "import spadscan.cli"], _env(cache))
            for _ in range(n)
        ]
        doc["import"] = {"spadscan_cli_s": min(sum(r.values()) for r in imp)}
        with tempfile.TemporaryDirectory() as out:
            per = _importtime([*CLI, "scan", "--out", out, "-q"], _env(cache))
        doc["import"]["scan_command_per_package_s"] = {
            k: round(v, 4) for k, v in per.items() if v >= 0.005
        }
        doc["import"]["scan_command_total_s"] = sum(per.values())
        spad = [_cli_json(cache, ["spad", "--flux-cps", "5e7"]) for _ in range(n)]
        doc["cli_rates"] = {
            "spad_setup": "automotive, 4 x 4 SPADs, 5e7 cps, 1000 cycles, warm; median of runs",
            "spad_avalanches_per_s_printed": statistics.median(r["events_per_s"] for r in spad),
            "spad_avalanches_per_cpu_s_printed": statistics.median(
                r["events_per_cpu_s"] for r in spad
            ),
            "spad_avalanches_per_s_printed_all_runs": [r["events_per_s"] for r in spad],
        }
        pr = [_cli_json(cache, ["power-ratio"]) for _ in range(n)]
        doc["cli_rates"]["power_ratio_rays_per_s_printed"] = max(
            r["rays_traced"] / r["elapsed_s"] for r in pr
        )
        if args.kernel_benchmarks:
            rates = doc["cli_rates"]
            for name, extra, keys in (
                ("bench_detector.py", [], ("avalanches_per_s", "avalanches_per_cpu_s")),
                (
                    "bench_detector.py",
                    [*_SPAD_WORKLOAD],
                    ("avalanches_per_s", "avalanches_per_cpu_s"),
                ),
                ("bench_raytrace.py", [], ("ours_rays_per_s",)),
            ):
                proc = subprocess.run(
                    [sys.executable, str(ROOT / "benchmarks" / name), *extra],
                    env=_env(cache),
                    capture_output=True,
                    text=True,
                    check=True,
                )
                out = json.loads(proc.stdout)  # an indented document, not one line
                for key in keys:
                    rates[f"{name}{' ' + ' '.join(extra) if extra else ''}:{key}"] = out[key]
                if name == "bench_detector.py" and not extra:
                    column = out["parameters"]
            # spad on the kernel benchmark's own workload (the automotive column, its rate)
            spad = [
                _cli_json(
                    cache,
                    [
                        "spad",
                        "--rows",
                        str(column["rows"]),
                        "--cols",
                        str(column["cols"]),
                        "--cycles",
                        str(column["n_cycles"]),
                        "--flux-cps",
                        repr(column["incident_cps"]),
                    ],
                )  # fmt: skip
                for _ in range(n)
            ]
            rates["spad_on_bench_detector_workload_avalanches_per_s"] = statistics.median(
                r["events_per_s"] for r in spad
            )
            rates["spad_on_bench_detector_workload_avalanches_per_cpu_s"] = statistics.median(
                r["events_per_cpu_s"] for r in spad
            )
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    doc["load_average_after"] = list(os.getloadavg())
    json.dump(doc, sys.stdout, indent=2)
    print()


if __name__ == "__main__":
    main()
