"""``run_scan``: a whole frame from config and scene to the files of ``spadscan scan``.

Order of work: every check that needs no tracing (config, scan plan against
the laser's repetition rate, scene loadable, output folder writable) first;
then the folder's lock (:class:`spadscan.outputs.folder.FolderLock`: a second
run on the same ``--out`` is refused, naming this one's pid); then the columns
(:mod:`spadscan.scan`) on forked worker processes that die with this one, each
saved by its worker as it finishes (:mod:`spadscan.scan_store`, in
``OUT/columns/``; the histogram cube in progress too, with ``save_histograms``);
then the frame's files, each written complete beside the columns and only then
moved into ``OUT`` together, ``metrics.json`` last
(:func:`spadscan.outputs.folder.commit_files`). So the previous frame in
``OUT`` stays whole until the new one is complete, a failed or interrupted run
leaves it untouched (plus the finished columns, which a rerun with the same
arguments resumes), and only files a scan writes are ever removed.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spadbase.constants import C_M_S
from spadbase.errors import ConfigError
from spadscan.config import Config
from spadscan.frame import ScanFrame
from spadscan.scan import (
    ColumnResult,
    ScanContext,
    check_scan,
    column_seeds,
    default_workers,
    run_columns,
)

__all__ = [
    "ScanResult",
    "run_scan",
    "check_out_dir",
    "frame_metrics",
    "max_range_m",
    "ScanInterrupted",
]

TOLERANCE_M = 0.15  # the paper's +-15 cm (Fig. 8)


class ScanInterrupted(RuntimeError):
    """Raised by ``run_scan(stop_after=k)`` after k new columns (tests of resuming)."""


@dataclass(frozen=True, eq=False)
class ScanResult:
    """What ``run_scan`` produced.

    Attributes
    ----------
    frame : ScanFrame
    metrics : dict
        The document of ``metrics.json``.
    out_dir : Path or None
        Where the files went (None: nothing written).
    resumed_columns : int
        Columns loaded from an earlier, interrupted run.
    """

    frame: ScanFrame
    metrics: dict[str, Any]
    out_dir: Path | None
    resumed_columns: int


def max_range_m(config: Config) -> float:
    """Largest range the histogram window holds, c T_window / 2 [m]."""
    return C_M_S * config.tdc.window_s / 2.0


def check_out_dir(out_dir: str | os.PathLike) -> Path:
    """Create ``out_dir`` if needed and prove it writable, before any work.

    Raises
    ------
    ConfigError
        Naming ``--out`` and the reason.
    """
    path = Path(out_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe.", delete=True):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(f"--out {str(out_dir)!r}: cannot write there ({reason})") from None
    return path


def frame_metrics(frame: ScanFrame, config: Config) -> dict[str, dict[str, Any]]:
    """Per architecture: ``spadscan.outputs.architecture_metrics`` against the truth."""
    from spadscan.outputs import architecture_metrics

    truth = frame.truth["range_m"]
    return {
        a: architecture_metrics(
            truth,
            frame.range_m[a],
            frame.valid[a],
            max_range_m=max_range_m(config),
            tolerance_m=TOLERANCE_M,
            truth_reflectivity=frame.truth["reflectivity"],
        )
        for a in frame.architectures
    }


def _peak_memory_mb(workers: int) -> dict[str, float]:
    """Peak resident memory [MB] of this process, of its largest worker process, and

    the bound ``parent + workers x largest worker`` on the whole run (it counts
    the pages a forked worker shares with its parent twice). Linux ru_maxrss
    is in KiB; the workers are reaped by then, so RUSAGE_CHILDREN holds them.
    """
    parent = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return {"parent": parent, "worker": child, "bound": parent + workers * child}


def run_scan(
    config: Config,
    scene: Any = "street",
    *,
    out_dir: str | os.PathLike | None = None,
    seed: int = 0,
    save_histograms: bool = False,
    workers: int | None = None,
    progress: bool = True,
    stop_after: int | None = None,
    preview: bool = True,
    intensity_images: bool = False,
    backend: str = "process",
) -> ScanResult:
    """Scan ``scene`` with the configured system; write the frame's files into ``out_dir``.

    Parameters
    ----------
    config : Config
        Resolved configuration (``scan``, ``laser``, ``receiver``, ``spad``, ``tdc``, ...).
    scene : str, path or SceneBundle
        ``"street"``, ``"lab"``, a scene file or a Virtual KITTI folder
        (:func:`spadscan.scenes.load_scene`), or a loaded bundle.
    out_dir : path, optional
        Output folder (module docstring); None computes the frame without files
        (and without resuming).
    seed : int
        Root seed (``spadscan.scan.column_seeds``).
    save_histograms : bool
        Also write ``histograms.h5``, the histogram cube per architecture.
    workers : int, optional
        Column workers [default: one per core]. Results do not depend on it.
    progress : bool
        Progress bar on stderr (tqdm; off when stderr is not a terminal).
    stop_after : int, optional
        Stop with :class:`ScanInterrupted` after this many new columns, as an
        interruption would (for tests of resuming).
    preview : bool
        Draw ``preview.png``.
    intensity_images : bool
        Also draw ``intensity.png``, one intensity image per architecture (Fig. 7).
    backend : {"process", "thread"}
        Forked worker processes (default: no GIL between columns) or threads
        (``spadscan.scan.run_columns``). Results do not depend on it.

    Returns
    -------
    ScanResult
    """
    t_start = time.perf_counter()
    plan, names = check_scan(config)
    from spadscan.jit_cache import SCAN_KERNELS, cold_kernels, note_compiling, stop_helpers

    # a first run compiles the kernels: say so now, once in this process (not per worker),
    # and start the helpers that compile the SPAD and TDC kernels on the other core while
    # this process loads the scene, builds the instrument and traces (issue 15)
    cold = note_compiling(SCAN_KERNELS) if progress else bool(cold_kernels(SCAN_KERNELS))
    helpers: list[Any] = []
    if cold and plan.pattern == "line":  # a scan with an instrument (ScanContext.build)
        from spadscan.jit_cache import compile_scan_ahead

        helpers = compile_scan_ahead(config.replace("numerics", threads=1), names)
    lock = None
    try:
        if isinstance(scene, str | os.PathLike):
            from spadscan.scenes import load_scene

            bundle = load_scene(scene, threads=1)
        else:
            bundle = scene
        out = check_out_dir(out_dir) if out_dir is not None else None
        if out is not None:
            from spadscan.outputs.folder import FolderLock

            # one run per folder (a second is refused, naming this process); the previous
            # frame's files stay untouched until this one's are complete (commit_files)
            lock = FolderLock(out).acquire()
    except BaseException:
        stop_helpers(helpers)
        raise
    try:
        if out is not None:
            _check_not_foreign(out, names)
        ctx = ScanContext.build(config, bundle, keep_histograms=save_histograms)
        seeds = column_seeds(seed, plan.n_cols)
        workers = default_workers() if workers is None else max(1, int(workers))
        columns: dict[int, ColumnResult] = {}
        store = cube = None
        if out is not None:
            from spadscan.scan_store import ColumnStore, scan_fingerprint

            fingerprint = scan_fingerprint(
                config.to_dict(),
                scene_arrays(bundle.scene),
                seed,
                {
                    "save_histograms": save_histograms,
                    "scene": bundle.name,
                    "objects": [(o.name, o.material) for o in bundle.scene.objects],
                },
            )
            store = ColumnStore(out, fingerprint, staged=output_names(names))
            done = store.open()
            if save_histograms:
                # the cube in progress lives with the columns, never under its final name
                cube = _open_cube(store.dir / "histograms.h5", fingerprint, config, plan, names)
                in_cube = cube.done
                done = [j for j in done if in_cube[j]]
            for j in done:
                col = store.load(j, n_rows=plan.n_rows, architectures=names)
                if col is not None:  # an unreadable or foreign file is simulated again
                    columns[j] = col
        return _scan_columns(
            config,
            bundle,
            plan,
            names,
            ctx,
            seeds,
            columns,
            store,
            cube,
            out=out,
            seed=seed,
            workers=workers,
            progress=progress,
            stop_after=stop_after,
            preview=preview,
            intensity_images=intensity_images,
            backend=backend,
            t_start=t_start,
            cold=cold,
            helpers=helpers,
        )
    finally:
        stop_helpers(helpers)
        if lock is not None:
            lock.release()


def output_names(architectures: Any) -> tuple[str, ...]:
    """Every file a scan may write into its output folder (``metrics.json`` marks completion)."""
    return (
        "frame.exr",
        *(f"points_{a}.ply" for a in architectures),
        "preview.png",
        "intensity.png",
        "histograms.h5",
        "metrics.json",
    )


def _check_not_foreign(out: Path, names: Any) -> None:
    """Refuse to replace files a scan would write that are not a scan's (before any work).

    A folder whose ``metrics.json`` a scan wrote, or with a scan's ``columns/``
    in progress, is ours; otherwise a ``frame.exr`` or ``preview.png`` there is
    the user's, and replacing it would lose it.
    """
    from spadscan.outputs import OutputError

    if _previous_files(out, names) or (out / "columns" / "manifest.json").is_file():
        return
    theirs = [n for n in output_names(names) if os.path.lexists(out / n)]
    if theirs:
        raise OutputError(
            f"--out {str(out)!r} holds {', '.join(theirs)} that no spadscan scan wrote "
            "(no metrics.json of a scan); move them away or choose another --out"
        )


def _previous_files(out: Path, names: Any) -> list[str]:
    """The files of the frame already in ``out`` (listed by its ``metrics.json``), if any.

    Only a ``metrics.json`` that spadscan wrote counts, and only the names a scan
    writes are taken from it, so a stray or edited file never makes a run delete
    anything else.
    """
    import json

    try:
        doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return []
    if not isinstance(doc, dict) or "architectures" not in doc:
        return []
    known = set(output_names(names)) | {
        f"points_{a}.ply" for a in doc.get("architectures", {}) if isinstance(a, str)
    }
    listed = doc.get("files", sorted(known))  # a frame from before the list was kept
    return [n for n in listed if isinstance(n, str) and n in known]


def _scan_columns(
    config: Config,
    bundle: Any,
    plan: Any,
    names: Any,
    ctx: ScanContext,
    seeds: Any,
    columns: dict[int, ColumnResult],
    store: Any,
    cube: Any,
    *,
    out: Path | None,
    seed: int,
    workers: int,
    progress: bool,
    stop_after: int | None,
    preview: bool,
    intensity_images: bool,
    backend: str,
    t_start: float,
    cold: bool,
    helpers: list[Any],
) -> ScanResult:
    """The columns still to do, then the frame's files (``run_scan`` holds the folder's lock).

    ``cold``: the look ahead found kernels to compile (``run_scan`` said so); ``helpers``:
    the processes compiling the SPAD and TDC kernels meanwhile (``jit_cache``)."""
    from spadscan.progress import progress_bar

    resumed = len(columns)
    todo = [j for j in range(plan.n_cols) if j not in columns]

    from spadscan.jit_cache import CompileWatch, stop_helpers

    # say it when numba does compile what the look ahead took for cached (a kernel
    # cached for other argument types), in whichever process compiles first
    watch = CompileWatch(say=progress, said=cold and progress).start()

    bar: Any = None
    new = 0
    writers = _WriterImports(out is not None, preview, intensity_images)

    def on_done(col: ColumnResult) -> None:
        nonlocal new
        writers.start_if_forked()
        if cube is not None and col.histograms is not None:
            cube.write_column(col.index, col.histograms)  # one writer: this process
        columns[col.index] = dataclass_without_histograms(col)
        if bar is not None:
            bar.update(1)
        new += 1
        if stop_after is not None and new >= stop_after:
            raise ScanInterrupted(f"stopped after {new} new columns")

    in_worker = None if store is None else store.save
    t_cols = time.perf_counter()
    try:
        # forked workers would each load the kernels from numba's cache on their first
        # column (~0.2 CPU-s each, warm; issue 15): they inherit them from here instead
        forking = backend == "process" and workers > 1 and len(todo) > 2
        if todo and (cold or forking):
            # the first column runs here, before the workers fork: they inherit the kernels
            # it compiled or loaded instead of each doing it, and the bar's time left starts
            # after it; cold, the helpers started by run_scan compile the SPAD and TDC
            # kernels into the cache meanwhile (the column waits for them before its chain)
            ctx.compile_helpers = list(helpers)
            try:
                run_columns(ctx, todo[:1], seeds, workers=1, on_done=on_done, in_worker=in_worker)
            finally:
                ctx.compile_helpers = []
                stop_helpers(helpers)  # done by now, or their work was just done here
            todo = todo[1:]
        # a bar on a terminal, else a line every few seconds (a log of an overnight run)
        bar = progress_bar(
            plan.n_cols, enabled=progress, initial=len(columns), unit="columns", desc="scan"
        )
        # once this phase's workers exist, the writers' libraries load beside them
        writers.forked = workers > 1 and len(todo) > 1
        run_columns(
            ctx,
            todo,
            seeds,
            workers=workers,
            on_done=on_done,
            backend=backend,
            in_worker=in_worker,
        )
    finally:
        watch.stop()
        if bar is not None:
            bar.close()
        if cube is not None and len(columns) < plan.n_cols:
            cube.close()
    columns_s = time.perf_counter() - t_cols

    writers.join()
    frame = ScanFrame.from_columns(plan, names, list(columns.values()))
    metrics = _metrics_document(
        config, bundle, frame, seed=seed, workers=workers, resumed=resumed, columns_s=columns_s
    )
    if out is not None:
        # every file is made complete beside the columns, then all replace the old frame
        stage = store.dir
        _write_outputs(
            stage, frame, config, metrics, preview=preview, intensity_images=intensity_images
        )
        if cube is not None:
            cube.close()
        metrics["elapsed_s"] = time.perf_counter() - t_start
        _set_memory(metrics, workers)
        files = [n for n in output_names(names) if (stage / n).is_file()]
        metrics["files"] = [*(n for n in files if n != "metrics.json"), "metrics.json"]
        from spadscan.outputs.folder import commit_files
        from spadscan.outputs.jsonfile import write_json

        write_json(metrics, str(stage / "metrics.json"))
        commit_files(
            out,
            {n: stage / n for n in metrics["files"]},
            marker="metrics.json",
            stale=_previous_files(out, names),
        )
        store.remove()
    else:
        metrics["elapsed_s"] = time.perf_counter() - t_start
        _set_memory(metrics, workers)
    return ScanResult(frame=frame, metrics=metrics, out_dir=out, resumed_columns=resumed)


class _WriterImports:
    """The frame's writers' libraries (OpenImageIO; matplotlib for a preview), imported on a
    thread of this process while the worker processes simulate the columns.

    They are the last ~0.4 s of imports of a warm ``spadscan scan`` and nothing needs them
    before the files (issue 15). The thread starts only once the columns' worker processes
    have been forked (:meth:`start_if_forked`, called as the first column comes back): a
    fork while a thread holds an import lock would leave the child unable to import that
    module. Nothing changes in what is written.
    """

    def __init__(self, files: bool, preview: bool, intensity_images: bool) -> None:
        self.modules = (
            ["spadscan.outputs.exr", "spadscan.outputs.ply"]
            + (["spadscan.outputs.preview"] if preview or intensity_images else [])
            if files
            else []
        )
        self.forked = False  # set when the workers of the current phase exist
        self._thread: Any = None

    def _run(self) -> None:
        import importlib

        for name in self.modules:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - the writer's own import says what is wrong
                return

    def start_if_forked(self) -> None:
        if self.forked and self._thread is None and self.modules:
            import threading

            self._thread = threading.Thread(target=self._run, name="spadscan-imports", daemon=True)
            self._thread.start()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()


def scene_arrays(scene: Any) -> tuple[np.ndarray, ...]:
    """What the fingerprint hashes of a scene: every mesh's vertices and faces, and the
    per-face BRDF parts (``Scene.packed_faces``)."""
    meshes = []
    for o in scene.objects:
        meshes += [np.asarray(o.mesh.vertices), np.asarray(o.mesh.faces)]
    return (*meshes, *scene.packed_faces)


def _set_memory(metrics: dict[str, Any], workers: int) -> None:
    mem = _peak_memory_mb(workers)
    metrics["peak_memory_mb"] = mem["bound"]
    metrics["peak_memory_mb_parent"] = mem["parent"]
    metrics["peak_memory_mb_worker"] = mem["worker"]


def dataclass_without_histograms(col: ColumnResult) -> ColumnResult:
    """The column without its histograms (they went to the cube): memory stays flat."""
    if col.histograms is None:
        return col
    import dataclasses

    return dataclasses.replace(col, histograms=None)


def _open_cube(path: Path, fingerprint: str, config: Config, plan: Any, names: Any) -> Any:
    """The histogram cube of this scan: resumed if it belongs to it, else made afresh."""
    import h5py

    from spadscan.outputs import HistogramCube

    if path.exists():
        try:
            with h5py.File(path, "r") as fh:
                same = fh.attrs.get("fingerprint") == fingerprint
        except OSError:
            same = False
        if same:
            return HistogramCube.open_or_create(
                path, names, plan.n_cols, plan.n_rows, config.tdc.n_bins, np.uint32
            )
        path.unlink()
    attrs = {
        "bin_s": config.tdc.bin_s,
        "window_s": config.tdc.window_s,
        "fingerprint": fingerprint,
        "cycles_per_position": plan.cycles,
    }
    return HistogramCube.create(
        path, names, plan.n_cols, plan.n_rows, config.tdc.n_bins, np.uint32, attrs
    )


def _metrics_document(
    config: Config,
    bundle: Any,
    frame: ScanFrame,
    *,
    seed: int,
    workers: int,
    resumed: int,
    columns_s: float,
) -> dict[str, Any]:
    signal = frame.signal_photons_per_cycle
    surface = np.isfinite(frame.truth["range_m"])
    return {
        "config": config.to_dict(),
        "scene": bundle.name,
        "scene_source": getattr(bundle, "source", ""),
        "frame_shape": [frame.plan.n_rows, frame.plan.n_cols],
        "pattern": frame.plan.pattern,
        "cycles_per_position": frame.plan.cycles,
        "seed": seed,
        "workers": workers,
        "elapsed_s": None,  # set once the files are written
        "columns_elapsed_s": columns_s,
        "stage_thread_s": frame.stage_s,
        "avalanches": int(frame.avalanches.sum()),
        "rays_traced": frame.rays_traced,
        "peak_memory_mb": None,
        "resumed_columns": resumed,
        "max_range_m": max_range_m(config),
        "tolerance_m": TOLERANCE_M,
        "surface_pixels": int(surface.sum()),
        "signal_photons_per_cycle": {
            "median_on_surfaces": float(np.median(signal[surface])) if surface.any() else None,
            "fraction_above_1": float(np.mean(signal[surface] > 1.0)) if surface.any() else None,
        },
        "architectures": frame_metrics(frame, config),
    }


def _write_outputs(
    out: Path,
    frame: ScanFrame,
    config: Config,
    metrics: dict[str, Any],
    *,
    preview: bool,
    intensity_images: bool = False,
) -> None:
    from spadscan.outputs import write_frame_exr, write_points_ply

    write_frame_exr(out / "frame.exr", frame.channels())
    points = {}
    for a in frame.architectures:
        xyz, intensity = frame.points(a)
        write_points_ply(out / f"points_{a}.ply", xyz, intensity)
        points[a] = (xyz, intensity)
    estimates = {
        a: (frame.range_m[a], frame.valid[a], frame.intensity[a]) for a in frame.architectures
    }
    if preview:
        from spadscan.outputs import write_preview  # matplotlib: only for a preview

        scan = config.scan
        clouds = {"truth": frame.truth_points(), **points}
        write_preview(
            out / "preview.png",
            frame.truth["range_m"],
            estimates,
            clouds,
            max_range_m=max_range_m(config),
            tolerance_m=TOLERANCE_M,
            title=f"{metrics['scene']}: {frame.plan.n_cols} x {frame.plan.n_rows}, "
            f"{frame.plan.cycles} cycles/position, "
            f"{config.ambient.irradiance_w_m2:g} W/m^2 ambient",
            fov_deg=(scan.fov_x_deg, scan.fov_y_deg),
        )
    if intensity_images:
        from spadscan.outputs import write_intensity_images

        write_intensity_images(
            out / "intensity.png",
            estimates,
            fov_deg=(config.scan.fov_x_deg, config.scan.fov_y_deg),
            title=f"{metrics['scene']}: intensity per architecture",
        )
