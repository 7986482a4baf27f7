"""Wall time and memory of the full automotive frame, split by stage, and how it scales.

Runs each measurement in a fresh interpreter (so ``peak_memory_mb`` is that
run's own ru_maxrss) and prints one JSON document:

- ``frame``: the default ``spadscan scan`` (automotive preset, ``street``, 192 x
  30 positions, 100 cycles, 10 klux, all four architectures): ``columns_s`` is
  the wall time of the simulation of every position (trace, flux, SPAD
  Monte-Carlo, four TDCs, depth) on all cores, ``outputs_s`` writing EXR, PLY,
  metrics and the preview, ``setup_s`` loading the scene and building the
  instrument; ``stage_thread_s`` sums each stage's time over the worker
  threads; the frame's avalanche count beside it.
- ``scaling``: ``columns_s`` for several columns x cycles, and the fitted cost
  per (column x cycle) and per column.
- ``one_process``: the frame's columns one after the other in one process
  (``threads=1``): CPU seconds (``time.process_time``) of the whole, of each stage
  (the stage timer run on the CPU clock), per numba entry kernel and of the Embree
  queries; ``stage_split`` sets each stage's CPU against that of its kernels (the
  rest is the Python and numpy around them); ``detector_tdc_split`` the same for
  the SPAD Monte-Carlo and the four TDCs inside ``detector_tdc`` (the TDCs: the
  CPU of ``tdc.HistogramAccumulator``'s calls, the detector: the rest of the
  stage), with each one's CPU per avalanche; the least CPU of ``--repeat`` runs.

Every run records the load average before and after it (the machine may be
shared: compare CPU seconds, not walls, under load) and the CPU seconds of
``run_scan`` in the parent and in its worker processes.

- ``parallel``: where the workers' time goes beside the columns, in the run of
  ``frame`` (each worker logs, per column, the CPU of ``simulate_column`` and of
  the hook that saves the column, and its own start): the first column's CPU
  beyond the median column (loading numba's kernels from the cache, the
  per-process Embree scene: once per worker), the columns' steady CPU, the
  store's ``save``, the rest of the workers' CPU (their start, the executor's
  loop, pickling), the gap between the workers' last columns, and the "ideal"
  wall (steady column CPU / workers); empty with one worker (no fork).

Numba's cache is warmed by a first, small run that is not reported.

    python benchmarks/bench_frame.py [--repeat 3] [--workers N] [--no-scaling] [--no-kernels]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

_CHILD = r"""
import json, os, resource, sys, time, tempfile
t0 = time.perf_counter()
load0 = os.getloadavg()[0]
from spadscan.config import load_config, resolve_config
from spadscan.pipeline import run_scan
from spadscan.scenes import load_scene
sets, workers, preview = json.loads(sys.argv[1])
config = resolve_config(load_config("automotive", None, sets))
# the parallel split: each forked worker logs its start and, per column, the CPU of the
# column and of the hook (the store's save); one short line appended per column
from spadscan import scan as S
LOG = tempfile.mkdtemp()
_init = S._forked_init
def _logged_init(parent_pid):
    t = time.perf_counter()
    _init(parent_pid)
    with open(os.path.join(LOG, f"{os.getpid()}.init"), "w") as f:
        f.write(json.dumps(t))
def _logged_column(j, ss):
    ctx, hook = S._FORKED
    t, c = time.perf_counter(), time.process_time()
    col = S.simulate_column(ctx, j, ss)
    c1 = time.process_time()
    if hook is not None:
        hook(col)
    with open(os.path.join(LOG, f"{os.getpid()}.cols"), "a") as f:
        f.write(json.dumps([t, time.perf_counter(), c1 - c, time.process_time() - c1]) + "\n")
    return col
S._forked_init, S._forked_column = _logged_init, _logged_column
t1 = time.perf_counter()
bundle = load_scene("street", threads=1)
_ = bundle.scene.embree  # build the Embree scene now, not inside the first column
t2 = time.perf_counter()
def _cpu():
    r, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime, c.ru_utime + c.ru_stime
c2 = _cpu()
with tempfile.TemporaryDirectory() as out:
    result = run_scan(config, bundle, out_dir=out, seed=0, workers=workers, progress=False,
                      preview=preview)
t3 = time.perf_counter()
c3 = _cpu()
m = result.metrics
per_worker, steady, first_extra, saves, ends = [], 0.0, 0.0, 0.0, []
for name in sorted(os.listdir(LOG)):
    if not name.endswith(".cols"):
        continue
    pid = name.split(".")[0]
    rows = [json.loads(line) for line in open(os.path.join(LOG, name))]
    cpu = sorted(r[2] for r in rows)
    med = cpu[len(cpu) // 2]
    start = json.loads(open(os.path.join(LOG, pid + ".init")).read())
    per_worker.append({"columns": len(rows), "first_column_cpu_s": rows[0][2],
                       "median_column_cpu_s": med, "first_column_starts_s": rows[0][0] - start})
    first_extra += rows[0][2] - med
    steady += sum(cpu) - (rows[0][2] - med)
    saves += sum(r[3] for r in rows)
    ends.append(rows[-1][1])
n_w = max(1, len(per_worker))
parallel = {
    "workers_logged": len(per_worker), "per_worker": per_worker,
    "first_column_extra_cpu_s": first_extra, "steady_columns_cpu_s": steady,
    "store_save_cpu_s": saves,
    "other_worker_cpu_s": (c3[1] - c2[1]) - steady - first_extra - saves,
    "last_column_gap_s": (max(ends) - min(ends)) if ends else 0.0,
    "ideal_columns_s": steady / n_w,
}
print(json.dumps({
    "import_s": t1 - t0, "scene_s": t2 - t1, "total_s": t3 - t2,
    # CPU of run_scan (columns and files): this process and its (reaped) worker processes
    "run_scan_cpu_s": {"parent": c3[0] - c2[0], "workers": c3[1] - c2[1]},
    "load_average": [load0, os.getloadavg()[0]],
    "columns_s": m["columns_elapsed_s"], "outputs_s": (t3 - t2) - m["columns_elapsed_s"],
    "stage_thread_s": m["stage_thread_s"], "avalanches": m["avalanches"],
    "rays_traced": m["rays_traced"], "frame_shape": m["frame_shape"],
    "cycles_per_position": m["cycles_per_position"], "workers": m["workers"],
    "peak_memory_mb": m["peak_memory_mb"],
    "peak_memory_mb_parent": m["peak_memory_mb_parent"],
    "peak_memory_mb_worker": m["peak_memory_mb_worker"],
    "within_15cm_fraction": {a: v["within_15cm_fraction"]
                              for a, v in m["architectures"].items()},
    "parallel": parallel,
}))
"""


# The frame's columns one after the other in one process (threads=1): CPU time per
# stage and per kernel (time.process_time around every call of the numba entry kernels
# the chain calls from Python; the rest of a stage is numpy and Python around them).
_KERNELS = r"""
import collections, json, os, sys, time
from spadscan.config import load_config, resolve_config
from spadscan.scenes import load_scene
from spadscan import scan as S
import detector._kernels as DK, detector._sfc64 as DR, tdc._kernels as TK
acc, calls = collections.defaultdict(float), collections.Counter()
def wrap(mod, name, label):
    f = getattr(mod, name)
    def timed(*a, **k):
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.process_time() - t
            calls[label] += 1
    setattr(mod, name, timed)
for n in ("advance", "background_batch", "jitter_block", "fold_signal", "source_table"):
    wrap(DK, n, "detector." + n)
wrap(DR, "fill", "detector.sfc64_fill (the variates)")
for n in ("group_edges", "or_rising_edges", "first_photon_hist", "coincidence_hist",
          "multi_event_hist", "sst_level_hist", "sst_edge_hist", "peak_rows"):
    wrap(TK, n, "tdc." + n)
import raycast._kernels as RK, raycast._embree as RE, optics
OF = sys.modules["optics.photon_flux"]  # the module (optics.photon_flux is its function)
for n in ("backward_bounce", "pupil_rays", "trace_init", "trace_step", "shade_hits",
          "interact_rays", "add_visible", "start_paths", "landed_sums", "tree_level",
          "probe_cells", "background_bounce"):
    wrap(RK, n, "raycast." + n)
wrap(RE.EmbreeScene, "_run", "raycast.embree queries")
for n in ("_rows", "_deposit_convolve"):
    wrap(OF, n, "optics." + n)
# the TDCs inside the detector_tdc stage (the accumulator the detector streams into):
# their Python beside their kernels, and the detector's as the rest of the stage
import tdc.architectures as TA
tdc_cpu = [0.0]
for n in ("__call__", "histograms"):
    def timed_method(*a, _f=getattr(TA.HistogramAccumulator, n), **k):
        t = time.process_time()
        try:
            return _f(*a, **k)
        finally:
            tdc_cpu[0] += time.process_time() - t
    setattr(TA.HistogramAccumulator, n, timed_method)
# the stages timed in CPU seconds of this process (the timer's clock swapped), so that
# the split below does not depend on the machine's load
import types, spadscan.chain as CH
CH.time = types.SimpleNamespace(perf_counter=time.process_time)
config = resolve_config(load_config("automotive", None, json.loads(sys.argv[1])))
bundle = load_scene("street", threads=1)
_ = bundle.scene.embree
ctx = S.ScanContext.build(config, bundle)
seeds = S.column_seeds(0, ctx.plan.n_cols)
S.simulate_column(ctx, 0, seeds[0])  # numba's kernels loaded, buffers made
acc.clear(); calls.clear(); tdc_cpu[0] = 0.0
stage = collections.defaultdict(float)
load0 = os.getloadavg()[0]
c0, w0 = time.process_time(), time.perf_counter()
avalanches = 0
for j in range(ctx.plan.n_cols):
    col = S.simulate_column(ctx, j, seeds[j])
    avalanches += col.avalanches
    for k, v in col.elapsed_s.items():
        stage[k] += v
cpu = time.process_time() - c0
# each stage's CPU against the CPU of the kernels it calls: the rest is the Python and
# numpy around them
of_stage = {"detector": "detector_tdc", "tdc": "detector_tdc", "raycast": "raycast",
            "optics": "optics"}
split = {k: {"cpu_s": v, "kernels_cpu_s": 0.0} for k, v in stage.items()}
for label, v in acc.items():
    key = "depth" if label == "tdc.peak_rows" else of_stage[label.split(".")[0]]
    split[key]["kernels_cpu_s"] += v
for v in split.values():
    v["rest_s"] = v["cpu_s"] - v["kernels_cpu_s"]
# detector_tdc into the SPAD Monte-Carlo and the four TDCs, per avalanche too
tdc_k = sum(v for k, v in acc.items() if k.startswith("tdc.") and k != "tdc.peak_rows")
det_k = sum(v for k, v in acc.items() if k.startswith("detector."))
det = stage["detector_tdc"] - tdc_cpu[0]
per = 1e9 / max(avalanches, 1)
detector_tdc = {
    "detector": {"cpu_s": det, "kernels_cpu_s": det_k, "rest_s": det - det_k,
                 "ns_per_avalanche": det * per},
    "tdc": {"cpu_s": tdc_cpu[0], "kernels_cpu_s": tdc_k, "rest_s": tdc_cpu[0] - tdc_k,
            "ns_per_avalanche": tdc_cpu[0] * per},
}
print(json.dumps({
    "columns": ctx.plan.n_cols, "cpu_s": cpu, "wall_s": time.perf_counter() - w0,
    "load_average": [load0, os.getloadavg()[0]], "avalanches": avalanches,
    "stage_cpu_s": dict(stage),
    "kernel_cpu_s": dict(sorted(acc.items(), key=lambda kv: -kv[1])),
    "kernel_calls": dict(calls),
    "stage_split": split,
    "detector_tdc_split": detector_tdc,
}))
"""


def _kernel_split(sets: list[str]) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _KERNELS, json.dumps(sets)],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _run(sets: list[str], workers: int | None, preview: bool = True) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps([sets, workers, preview])],
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:  # say why: the child's own traceback, not only its command line
        sys.exit(f"bench_frame: a frame run failed (exit {out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of the full frame [3]")
    ap.add_argument("--workers", type=int, default=None, help="column threads [one per core]")
    ap.add_argument("--no-scaling", action="store_true", help="only the full frame")
    ap.add_argument(
        "--no-kernels", action="store_true", help="skip the per-kernel CPU split (one process)"
    )
    args = ap.parse_args()

    _run(["scan.fov_x_deg=2"], args.workers, preview=False)  # warm numba's cache
    runs = [_run([], args.workers) for _ in range(max(1, args.repeat))]
    best = min(runs, key=lambda r: r["columns_s"])
    doc: dict = {
        "machine_cores": len(__import__("os").sched_getaffinity(0)),
        "frame": best,
        "frame_columns_s_all_runs": [r["columns_s"] for r in runs],
        "frame_total_s_all_runs": [r["total_s"] for r in runs],
        "targets": {"frame_s": 1.0, "memory_mb": 2048},
    }
    if not args.no_kernels:
        split = [_kernel_split([]) for _ in range(max(1, args.repeat))]
        doc["one_process"] = min(split, key=lambda r: r["cpu_s"])
        doc["one_process_cpu_s_all_runs"] = [r["cpu_s"] for r in split]
    if not args.no_scaling:
        sizes = [(48, 100), (96, 100), (192, 100), (192, 50), (192, 200)]
        rows = []
        for cols, cycles in sizes:
            # keep within the repetition rate: the budget is a property of the full frame
            sets = [
                f"scan.fov_x_deg={cols * 0.5}",
                f"scan.cycles_per_position={cycles}",
                "scan.frame_rate_hz=0",
            ]
            r = _run(sets, args.workers, preview=False)
            rows.append(
                {
                    "columns": cols,
                    "cycles": cycles,
                    "columns_s": r["columns_s"],
                    "avalanches": r["avalanches"],
                    "stage_thread_s": r["stage_thread_s"],
                }
            )
        import numpy as np

        a = np.array([[r["columns"] * r["cycles"], r["columns"]] for r in rows], float)
        t = np.array([r["columns_s"] for r in rows])
        (per_col_cycle, per_col), *_ = np.linalg.lstsq(a, t, rcond=None)
        doc["scaling"] = {
            "rows": rows,
            "fit": {
                "model": "columns_s = a x columns x cycles + b x columns",
                "a_s_per_column_cycle": per_col_cycle,
                "b_s_per_column": per_col,
                "max_relative_residual": float(
                    np.max(np.abs(a @ [per_col_cycle, per_col] - t) / t)
                ),
            },
        }
    json.dump(doc, sys.stdout, indent=2)
    print()


if __name__ == "__main__":
    main()
