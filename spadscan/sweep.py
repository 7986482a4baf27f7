"""Design sweeps on Dask (issue 14): a spec's points as tasks, stored as they finish.

``run_sweep(spec, out_dir)`` checks the whole spec first (every point's config
resolves, :mod:`spadscan.sweep_spec`), then runs each point not yet stored as
one task on a ``dask.distributed`` cluster: a ``LocalCluster`` of ``workers``
single-threaded processes by default, or an existing scheduler
(``scheduler="tcp://HOST:PORT"``), on which the same sweep runs unchanged.

Guarantees
----------
- **Deterministic**: a point's numbers depend on the sweep seed and its
  coordinates only (:mod:`spadscan.sweep_workloads`, Seeds), never on the
  order of execution, the worker count or the design's other points.
- **Idempotent, stored at once**: each finished point is written by the
  client, atomically (``spadscan.outputs.atomic_path``), to
  ``DIR/points/<point id>.json``, the id being its fingerprint (resolved
  config, coordinates, seed, workload). A point is stored once whatever
  happens: a task of a killed worker is rerun by the scheduler and gives the
  same record, which replaces nothing twice; the table is built from the
  stored files, one per point.
- **Resumable**: ``resume=True`` loads the stored points of this spec and
  runs only the others; the table equals an uninterrupted sweep's. Without
  it, a folder that already holds stored points is refused (no silent reuse).
- **Cleaned up**: the local cluster is closed on every exit path (an
  exception, Ctrl-C); the CLI turns SIGTERM into the same path. Its workers
  are daemon processes of this one.

Files of ``DIR``
----------------
``points/<id>.json`` (one per point), ``results.csv`` (the table),
``max_range.csv`` (``range_curve``: the maximum range at 90 % detection),
``figures/*.png`` (:mod:`spadscan.sweep_figures`), and ``sweep.json`` last
(spec, points, timing, engine): until it exists the folder holds no complete
sweep.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import io
import itertools
import json
import math
import os
import statistics
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spadbase.errors import ConfigError, SpadscanError
from spadscan.sweep_spec import (
    FrameWorkload,
    Point,
    RangeCurveWorkload,
    SweepSpec,
    load_spec,
    plan_points,
)
from spadscan.sweep_workloads import (
    FRAME_COLUMNS,
    RANGE_CURVE_COLUMNS,
    PointTask,
    point_seed_sequence,
    run_point,
)

__all__ = [
    "DETECTION_LEVEL",
    "SweepError",
    "SweepInterrupted",
    "SweepResult",
    "code_fingerprint",
    "dispatch_gaps_s",
    "max_range_rows",
    "read_results_csv",
    "results_rows",
    "run_sweep",
    "tail_idle_fraction",
]

DETECTION_LEVEL = 0.9
"""The headline: the maximum range at which ``detection_fraction`` >= 90 %."""

POINT_FORMAT = "spadscan.sweep.point/1"
PROGRESS_INTERVAL_S = 5.0  # one progress line this often when stderr is not a terminal
PACKAGES = ("spadbase", "raycast", "optics", "detector", "tdc", "spadscan")
# Dask's nanny starts its workers with glibc's MALLOC_TRIM_THRESHOLD_=65536 (to hand
# freed memory back to the OS; distributed.yaml, nanny.pre-spawn-environ). A point
# allocates and frees arrays of megabytes for every measurement, and with that
# threshold each one comes back as fresh pages: ~6x the minor page faults and ~15-20 %
# more CPU a point (measured: docs/sweep.md, Cost). The workers keep glibc's default (or the
# variable as the user set it, which they inherit).
_TRIM_KEY = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"


class SweepError(SpadscanError):
    """A point failed, or the cluster cannot run the sweep."""


class SweepInterrupted(RuntimeError):
    """Raised by ``run_sweep(stop_after=k)`` after k newly stored points (tests of resuming)."""


@dataclass(frozen=True, eq=False)
class SweepResult:
    """What ``run_sweep`` produced.

    Attributes
    ----------
    out_dir : Path
    columns : tuple of str
        Columns of ``results.csv``.
    rows : list of dict
        The table, in design order.
    document : dict
        ``sweep.json``.
    computed, resumed : int
        Points run by this call and points loaded from an earlier one.
    """

    out_dir: Path
    columns: tuple[str, ...]
    rows: list[dict[str, Any]]
    document: dict[str, Any]
    computed: int
    resumed: int


# ----------------------------------------------------------------------------- code identity
@functools.cache
def code_fingerprint() -> str:
    """SHA-256 over the sources of the project's packages and presets (the code a worker runs)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.suffix in (".py", ".toml") and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()


def worker_info() -> dict[str, Any]:
    """Run on each worker: where its code comes from and what it is."""
    import platform
    import socket

    import dask
    import distributed
    import numpy

    import spadscan

    return {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "python": platform.python_version(),
        "spadscan_file": spadscan.__file__,
        "code": code_fingerprint(),
        "dask": dask.__version__,
        "distributed": distributed.__version__,
        "numpy": numpy.__version__,
    }


def warm_up(raw_config: Mapping[str, Any]) -> float:
    """Run on each worker before the points: import and load the compiled kernels [s].

    One cycle of one macro-pixel on the first point's config with few rays, so
    that the first point's run time is not its worker's start-up (numba's cache).
    """
    t0 = time.perf_counter()
    from spadscan.config import resolve_config
    from spadscan.histogram import run_histogram

    raw = {section: dict(values) for section, values in raw_config.items()}
    raw.setdefault("numerics", {}).update(rays=64, threads=1)
    config = resolve_config(raw)
    distance = min(config.target.distance_m, 0.4 * _window_range_m(config))
    run_histogram(config.replace("target", distance_m=distance), n_cycles=1, seed=0)
    return time.perf_counter() - t0


def _window_range_m(config: Any) -> float:
    from spadbase.constants import C_M_S

    return C_M_S * config.tdc.window_s / 2.0


# ----------------------------------------------------------------------------- the engine
@contextmanager
def open_engine(scheduler: str | None, workers: int | None) -> Iterator[tuple[Any, dict]]:
    """A ``distributed.Client`` on a new ``LocalCluster`` or on ``scheduler``; closed on exit.

    Yields
    ------
    client : distributed.Client
    engine : dict
        What ran the sweep (for ``sweep.json``).
    """
    import logging

    import dask
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    if scheduler is None:
        n = default_workers() if workers is None else workers
        # single-threaded processes: the kernels release the GIL but the Python between them
        # does not, and a point never shares its worker; no dashboard (no port to collide on)
        with warnings.catch_warnings(), dask.config.set({_TRIM_KEY: None}):
            # the scheduler's HTTP server takes another port when 8787 is busy: not our concern
            warnings.filterwarnings("ignore", message="Port .* is already in use")
            cluster_cm = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
        with cluster_cm as cluster, Client(cluster) as client:
            engine = {
                "kind": "LocalCluster",
                "scheduler": cluster.scheduler_address,
                "workers": n,
                "threads_per_worker": 1,
                "start_s": time.perf_counter() - t0,
            }
            yield client, engine
        return
    try:
        client_cm = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    with client_cm as client:
        try:
            client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            raise ConfigError(f"--scheduler {scheduler}: no worker joined within 60 s") from None
        info = client.scheduler_info()
        nthreads = [w.get("nthreads", 1) for w in info.get("workers", {}).values()]
        engine = {
            "kind": "scheduler",
            "scheduler": scheduler,
            "workers": len(nthreads),
            "threads_per_worker": max(nthreads) if nthreads else 0,
            "start_s": time.perf_counter() - t0,
        }
        yield client, engine


def default_workers() -> int:
    """Local workers: one per core [-]."""
    from spadscan.scan import default_workers as per_core

    return per_core()


def _check_workers(client: Any, engine: dict[str, Any]) -> dict[str, Any]:
    """Every worker must run this code (same sources): else the table would mix versions."""
    infos = client.run(worker_info, on_error="return")
    mine = code_fingerprint()
    for address, info in infos.items():
        if isinstance(info, BaseException):
            raise SweepError(
                f"--scheduler {engine['scheduler']}: worker {address} cannot run spadscan "
                f"({type(info).__name__}: {info})"
            )
        if info["code"] != mine:
            raise SweepError(
                f"--scheduler {engine['scheduler']}: worker {address} runs other spadscan code "
                f"({info['spadscan_file']} on {info['host']}); install this version there"
            )
    return infos


def _warm_up_workers(client: Any, raw_config: Mapping[str, Any]) -> dict[str, float]:
    """:func:`warm_up` as one task per worker (in its thread pool: its event loop stays free)."""
    futures = {
        address: client.submit(
            warm_up, raw_config, workers=[address], allow_other_workers=False, pure=False
        )
        for address in client.scheduler_info()["workers"]
    }
    return {address: float(f.result()) for address, f in futures.items()}


# ----------------------------------------------------------------------------- the store
class PointStore:
    """``DIR/points/<id>.json``: one finished point per file, written atomically."""

    def __init__(self, out_dir: Path) -> None:
        self.folder = out_dir / "points"

    def open(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, point: Point) -> Path:
        return self.folder / f"{point.point_id}.json"

    def existing(self) -> list[Path]:
        return sorted(self.folder.glob("*.json")) if self.folder.is_dir() else []

    def load(self, point: Point) -> dict[str, Any] | None:
        """The stored record of ``point``, or None (absent, unreadable, or another point's)."""
        path = self.path(point)
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        if record.get("format") != POINT_FORMAT or record.get("fingerprint") != point.fingerprint:
            return None
        return record

    def save(self, record: dict[str, Any]) -> None:
        from spadscan.outputs._atomic import atomic_path
        from spadscan.outputs.jsonfile import to_jsonable

        final = self.folder / f"{record['point_id']}.json"
        with atomic_path(final) as tmp:
            tmp.write_text(json.dumps(to_jsonable(record), indent=1) + "\n")


# ----------------------------------------------------------------------------- progress
class _Progress:
    """Points done: a tqdm bar on a terminal, else a line every few seconds (for logs)."""

    def __init__(self, total: int, initial: int, enabled: bool) -> None:
        self.total, self.done, self.initial = total, initial, initial
        self.t0 = time.perf_counter()
        self.bar: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if not enabled:
            return
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="pt", desc="sweep", file=sys.stderr)
        else:
            self._thread = threading.Thread(target=self._ticker, daemon=True)
            self._thread.start()

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        new = self.done - self.initial
        left = self.total - self.done
        eta = f", ETA {_hms(elapsed / new * left)}" if new and left else ""
        return f"sweep: {self.done}/{self.total} points, {_hms(elapsed)} elapsed{eta}"

    def _ticker(self) -> None:
        while not self._stop.wait(PROGRESS_INTERVAL_S):
            print(self.line(), file=sys.stderr, flush=True)

    def update(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            print(self.line(), file=sys.stderr, flush=True)
        if self.bar is not None:
            self.bar.close()


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# ----------------------------------------------------------------------------- run
def run_sweep(
    spec: SweepSpec | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    sets: Sequence[str] = (),
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    progress: bool = True,
    figures: bool = True,
    stop_after: int | None = None,
    on_stored: Callable[[Any, dict[str, Any]], None] | None = None,
) -> SweepResult:
    """Run every point of ``spec`` on Dask; write the table, figures and ``sweep.json``.

    Parameters
    ----------
    spec : SweepSpec or path
        The spec (:func:`spadscan.sweep_spec.load_spec` reads a file).
    out_dir : path
        Output folder (module docstring).
    sets : sequence of str
        ``--set section.key=value`` applied to every point (after the spec's overrides).
    scheduler : str, optional
        Address of an existing Dask scheduler; default a new ``LocalCluster``.
    workers : int, optional
        Worker processes of the local cluster [one per core]. The table does not depend on it.
    resume : bool
        Reuse the points already stored in ``out_dir`` (module docstring).
    progress : bool
        Progress on stderr.
    figures : bool
        Draw ``figures/*.png``.
    stop_after : int, optional
        Raise :class:`SweepInterrupted` after this many newly stored points (tests).
    on_stored : callable, optional
        ``on_stored(client, record)`` in this process after each newly stored point (tests).

    Returns
    -------
    SweepResult

    Raises
    ------
    ConfigError
        A bad spec, option or output folder: before any work.
    SweepError
        A point failed (the points stored so far are kept for ``resume``).
    """
    t_start = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers} must be >= 1")
    if scheduler is not None and workers is not None:
        raise ConfigError("--workers sizes the local cluster; an existing --scheduler has its own")
    points, configs = plan_points(spec, sets)
    if isinstance(spec.workload, FrameWorkload):
        _check_scene(spec)
    from spadscan.pipeline import check_out_dir

    out = check_out_dir(out_dir)
    from spadscan.outputs.folder import FolderLock

    # one sweep at a time on a folder: a second is refused naming the holder's pid
    with FolderLock(out):
        store = PointStore(out)
        existing = store.existing()
        if existing and not resume:
            raise ConfigError(
                f"--out {str(out_dir)!r} already holds {len(existing)} stored points of a sweep: "
                "pass --resume to reuse them, or choose another --out"
            )
        t_plan = time.perf_counter() - t_start
        # no complete sweep here until sweep.json is rewritten; no table of an earlier run either
        for name in ("sweep.json", "results.csv", "max_range.csv"):
            (out / name).unlink(missing_ok=True)
        store.open()
        records: dict[str, dict[str, Any]] = {}
        for point in points:
            record = store.load(point) if resume else None
            if record is not None:
                records[point.point_id] = record
        resumed = len(records)
        stale = sum(r.get("code") != code_fingerprint() for r in records.values())
        if stale:
            # the fingerprint holds the version, not the sources: say so rather than mix silently
            warnings.warn(
                f"--resume: {stale} of the {resumed} stored points were computed by other spadscan "
                "sources; start a new --out to recompute them",
                stacklevel=2,
            )
        todo = [p for p in points if p.point_id not in records]

        engine: dict[str, Any] = {"kind": "none (every point resumed)"}
        compute_s = warm_s = 0.0
        if todo:
            with open_engine(scheduler, workers) as (client, engine):
                engine["worker_info"] = _check_workers(client, engine)
                t0 = time.perf_counter()
                engine["warm_up_s"] = _warm_up_workers(client, todo[0].raw_config)
                warm_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                try:
                    _compute(
                        client, spec, out, store, todo, records, progress, stop_after, on_stored
                    )
                finally:
                    compute_s = time.perf_counter() - t0
                engine["workers_at_end"] = len(client.scheduler_info().get("workers", {}))

        t_tables = time.perf_counter()
        columns, rows = results_rows(spec, points, records)
        _write_csv(out / "results.csv", columns, rows)
        extra: dict[str, Any] = {}
        if isinstance(spec.workload, RangeCurveWorkload):
            mcols, mrows = max_range_rows(spec, rows)
            _write_csv(out / "max_range.csv", mcols, mrows)
            extra["max_range"] = mrows
        if figures:
            from spadscan.sweep_figures import write_figures

            extra["figures"] = write_figures(out / "figures", spec, rows, extra.get("max_range"))
        new_ids = {p.point_id for p in todo}
        document = _document(
            spec,
            points,
            records,
            new_ids,
            sets=sets,
            engine=engine,
            timing={
                "plan_s": t_plan,
                "warm_up_s": warm_s,
                "compute_s": compute_s,
                "tables_figures_s": time.perf_counter() - t_tables,
                "elapsed_s": time.perf_counter() - t_start,
            },
            extra=extra,
        )
        from spadscan.outputs.jsonfile import write_json

        write_json(document, str(out / "sweep.json"))  # last: marks the sweep complete
        return SweepResult(out, columns, rows, document, len(todo), resumed)


def _check_scene(spec: SweepSpec) -> None:
    """A frame workload's scene loads (before any work; workers load it again)."""
    from spadscan.scenes import load_scene

    assert isinstance(spec.workload, FrameWorkload)
    try:
        load_scene(spec.workload.scene, threads=1)
    except SpadscanError as exc:
        raise ConfigError(f"{spec.source}: workload.scene: {exc}") from None


def _compute(
    client: Any,
    spec: SweepSpec,
    out: Path,
    store: PointStore,
    todo: Sequence[Point],
    records: dict[str, dict[str, Any]],
    progress: bool,
    stop_after: int | None,
    on_stored: Callable[[Any, dict[str, Any]], None] | None,
) -> None:
    """Submit one task per point; store each record as its future completes."""
    import secrets

    from distributed import as_completed

    keep = isinstance(spec.workload, FrameWorkload) and spec.workload.keep_frames
    run_token = secrets.token_hex(4)
    by_key: dict[str, Point] = {}
    futures = []
    for point in todo:
        task = PointTask(
            point_id=point.point_id,
            fingerprint=point.fingerprint,
            coords=point.coords,
            raw_config=point.raw_config,
            seed=spec.seed,
            workload=spec.workload,
            frame_dir=str(out / "frames" / point.point_id) if keep else None,
        )
        # one key per point and run: a rerun (killed worker) is the same task; a later run
        # on the same scheduler never meets the cancelled tasks of an interrupted one
        key = f"spadscan-sweep-point-{point.fingerprint[:24]}-{run_token}"
        futures.append(client.submit(run_point, task, key=key, pure=False))
        by_key[key] = point
    bar = _Progress(len(records) + len(todo), len(records), progress)
    new = 0
    try:
        for future in as_completed(futures):
            point = by_key[future.key]
            try:
                record = future.result()
            except SpadscanError as exc:
                raise SweepError(f"{spec.source}: point {_where(point)}: {exc}") from exc
            except Exception as exc:
                if type(exc).__name__ == "KilledWorker":
                    raise SweepError(
                        f"{spec.source}: point {_where(point)} killed every worker it ran on "
                        f"(out of memory?): {exc}"
                    ) from exc
                raise
            store.save(record)
            records[point.point_id] = record
            bar.update()
            new += 1
            if on_stored is not None:
                on_stored(client, record)
            if stop_after is not None and new >= stop_after:
                raise SweepInterrupted(f"stopped after {new} new points")
    finally:
        bar.close()
        pending = [f for f in futures if not f.done()]
        if pending:
            try:  # an existing cluster must not go on with an abandoned sweep
                client.cancel(pending)
            except Exception:  # a lost connection: the scheduler drops them with the client
                pass


def _where(point: Point) -> str:
    if not point.coords:
        return "base"
    return ", ".join(f"{k} = {v!r}" for k, v in point.coords.items())


# ----------------------------------------------------------------------------- tables
def results_rows(
    spec: SweepSpec, points: Sequence[Point], records: Mapping[str, dict[str, Any]]
) -> tuple[tuple[str, ...], list[dict[str, Any]]]:
    """The table of ``results.csv``: the axis keys, the workload's columns, ``point_id``.

    Rows in design order, each point's in the order its task produced them
    (architectures in registry order, distances ascending, reflectivities ascending).
    """
    cols = RANGE_CURVE_COLUMNS if isinstance(spec.workload, RangeCurveWorkload) else FRAME_COLUMNS
    columns = (*spec.axis_keys, *cols, "point_id")
    rows = []
    for point in points:
        record = records.get(point.point_id)
        if record is None:
            continue
        for row in record["rows"]:
            rows.append(
                {**point.coords, **{c: row.get(c) for c in cols}, "point_id": point.point_id}
            )
    return columns, rows


def max_range_rows(
    spec: SweepSpec, rows: Sequence[Mapping[str, Any]], level: float = DETECTION_LEVEL
) -> tuple[tuple[str, ...], list[dict[str, Any]]]:
    """The maximum range at ``level`` detection, per point, architecture and reflectivity.

    ``max_range_m`` is the farthest swept distance with ``detection_fraction >=
    level`` (no interpolation between distances), ``min_range_m`` the nearest
    (near targets can fail too: pile-up of a bright return biases the
    estimate beyond the tolerance); ``continuous`` says whether every swept
    distance between them passes; ``limit`` is ``within`` (a farther swept
    distance fails), ``beyond_farthest`` (the farthest passes: the true
    maximum lies beyond the sweep, a lower bound) or ``none`` (no distance
    passes: both ranges empty).
    """
    keys = spec.axis_keys
    groups: dict[tuple[str, str, float], list[Mapping[str, Any]]] = {}
    for row in rows:
        gkey = (row["point_id"], row["architecture"], row["reflectivity"])
        groups.setdefault(gkey, []).append(row)
    columns = (
        *keys,
        "architecture",
        "reflectivity",
        "max_range_m",
        "min_range_m",
        "continuous",
        "limit",
        "point_id",
    )
    out = []
    for (pid, arch, rho), unsorted in groups.items():
        group = sorted(unsorted, key=lambda r: r["distance_m"])
        passed = [r["detection_fraction"] >= level for r in group]
        if any(passed):
            first = passed.index(True)
            last = len(passed) - 1 - passed[::-1].index(True)
            best, nearest = group[last]["distance_m"], group[first]["distance_m"]
            continuous = all(passed[first : last + 1])
            limit = "beyond_farthest" if last == len(group) - 1 else "within"
        else:
            best = nearest = None
            continuous = False
            limit = "none"
        out.append(
            {
                **{k: group[0][k] for k in keys},
                "architecture": arch,
                "reflectivity": rho,
                "max_range_m": best,
                "min_range_m": nearest,
                "continuous": continuous,
                "limit": limit,
                "point_id": pid,
            }
        )
    return columns, out


def _cell(value: Any) -> str:
    """CSV text: floats in repr (round-trip exact), None and NaN empty."""
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def _write_csv(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    from spadscan.outputs._atomic import atomic_path

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def read_results_csv(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """``results.csv`` as a list of dicts of strings (for comparisons and scripts)."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ----------------------------------------------------------------------------- sweep.json
def dispatch_gaps_s(records: Sequence[Mapping[str, Any]]) -> list[float]:
    """Per worker process, the time from the end of one point to the start of its next [s].

    The engine's own cost per point: scheduling, transfer, the worker's
    bookkeeping (start and end times are the worker's clock, ``time.time``).
    """
    by_worker: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    for r in records:
        w = r.get("worker") or {}
        by_worker.setdefault((str(w.get("host")), int(w.get("pid", 0))), []).append(r)
    gaps: list[float] = []
    for recs in by_worker.values():
        recs = sorted(recs, key=lambda r: r["started_unix"])
        gaps += [b["started_unix"] - a["finished_unix"] for a, b in itertools.pairwise(recs)]
    return gaps


def tail_idle_fraction(records: Sequence[Mapping[str, Any]], workers: int) -> float:
    """Share of ``workers`` x (first start to last end) spent idle after a worker's last point.

    A sweep of few, uneven points per worker ends with workers waiting for the
    last ones: that is the design's granularity, not the engine's cost.
    """
    start = min(r["started_unix"] for r in records)
    end = max(r["finished_unix"] for r in records)
    if end <= start or workers < 1:
        return 0.0
    last: dict[tuple[str, int], float] = {}
    for r in records:
        w = r.get("worker") or {}
        key = (str(w.get("host")), int(w.get("pid", 0)))
        last[key] = max(last.get(key, start), r["finished_unix"])
    # with no worker replaced on the way (killed) there is one process per worker
    idle = sum(end - t for t in last.values()) + max(0, workers - len(last)) * (end - start)
    return min(1.0, max(0.0, idle / (workers * (end - start))))


def _document(
    spec: SweepSpec,
    points: Sequence[Point],
    records: Mapping[str, dict[str, Any]],
    new_ids: set[str],
    *,
    sets: Sequence[str],
    engine: dict[str, Any],
    timing: dict[str, Any],
    extra: dict[str, Any],
) -> dict[str, Any]:
    import dask

    import spadscan

    new_records = [records[p.point_id] for p in points if p.point_id in new_ids]
    run_s = [r["run_s"] for r in new_records]
    n_workers = int(engine.get("workers", 0) or 0)
    compute_s = timing["compute_s"]
    if run_s and compute_s > 0 and n_workers:
        # share of the workers' time spent outside the points: dispatch, transfer, storing
        # on the client, and workers idle at the tail of the sweep
        overhead = 1.0 - sum(run_s) / (n_workers * compute_s)
        gaps = dispatch_gaps_s(new_records)
        timing = {
            **timing,
            "points_run": len(run_s),
            "point_run_s_mean": sum(run_s) / len(run_s),
            "point_run_s_sum": sum(run_s),
            "wall_s_per_point": compute_s * n_workers / len(run_s),
            "points_per_hour": 3600.0 * len(run_s) / compute_s,
            "overhead_fraction": overhead,
            "tail_idle_fraction": tail_idle_fraction(new_records, n_workers),
            "dispatch_gap_s_median": statistics.median(gaps) if gaps else None,
            # the engine's own share: the gaps between a worker's points against the points
            "engine_overhead_fraction": sum(gaps) / (sum(gaps) + sum(run_s)) if gaps else None,
        }
    point_docs = []
    for p in points:
        r = records[p.point_id]
        ss = point_seed_sequence(spec.seed, p.coords)
        point_docs.append(
            {
                "index": p.index,
                "point_id": p.point_id,
                "coords": p.coords,
                "fingerprint": p.fingerprint,
                "seed_spawn_key": list(ss.spawn_key),
                "resumed": p.point_id not in new_ids,
                "run_s": r["run_s"],
                "worker": r.get("worker"),
                "detail": r.get("detail"),
            }
        )
    return {
        "format": "spadscan.sweep/1",
        "spec": spec.document,
        "spec_source": spec.source,
        "base": {
            "preset": spec.preset,
            "config_file": None if spec.config_path is None else str(spec.config_path),
            "overrides": list(spec.overrides),
            "sets": list(sets),
        },
        "seed": spec.seed,
        "axes": list(spec.axis_keys),
        "design": {"kind": spec.design.kind, "samples": spec.design.samples},
        "workload": spec.workload.to_dict(),
        "n_points": len(points),
        "points": point_docs,
        "timing": timing,
        "engine": {**engine, "dask": dask.__version__},
        "spadscan": {"version": spadscan.__version__, "code": code_fingerprint()},
        "detection_level": DETECTION_LEVEL,
        **({"figures": extra["figures"]} if "figures" in extra else {}),
    }
