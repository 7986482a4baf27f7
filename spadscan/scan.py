r"""A full scan: every position through raycast -> optics -> detector -> the four TDCs -> depth.

The composition behind ``spadscan scan`` (issue 5; Patanwala et al., sections
IV and V.B). Two scan patterns (``scan.pattern``):

``line`` (the automotive system of Tables I and II)
    A vertical laser line (:class:`raycast.beam.LineBeam`, fan
    ``laser.fan_angle_rad``) lights one column of the field; the receiver's
    active column of macro-pixels (120 x 4 SPADs = 30 macro-pixels) looks at
    it. Laser and receiver turn together from column to column (a descanned
    head: :class:`raycast.geometry.Pose` by the column's azimuth), so one
    **position** is one column, traced once for all its macro-pixels, and
    its SPAD array runs as one free-running Monte-Carlo, crosstalk across
    macro-pixel borders included.
``raster`` (the lab scanner)
    The galvos point beam and receiver at one position at a time; the sensor
    is one macro-pixel. A column of the frame is a sequence of positions.

Columns are independent and run in parallel (forked worker processes by
default, or threads), each with its own seeds: child ``j`` of
``SeedSequence(seed)`` for column ``j`` (:func:`children`), whose children
are the stages of :data:`spadscan.histogram.STAGES` (per position in
``raster``).
A frame is therefore bit-identical whatever the worker count and the order
in which columns finish, and a scan interrupted and rerun with the same
arguments resumes from the columns already on disk (:mod:`spadscan.scan_store`).

Frame coordinates: row 0 is the top of the field, column 0 its left edge;
column ``j`` is centred on azimuth :math:`-\mathrm{FoV}_x / 2 + (j + 1/2)\,
\delta_x` (positive to the right, +x of the scene frame of ``docs/scenes.md``).
Ranges are along each macro-pixel's centre ray from the pupil (the truth) and
:math:`c t / 2` of the TDC's return time (the estimates), which agree because
the delays are round-trip path lengths from the pupil reference plane.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from spadbase.errors import ConfigError
from spadscan.chain import ChainParams, ChainResult, StageTimer, flux_from_response, run_chain
from spadscan.config import Config
from spadscan.histogram import STAGES, detected_signal_photons_per_spad, resolve_architectures

if TYPE_CHECKING:
    from raycast import OpticalResponse
    from raycast.instrument import Instrument
    from spadscan.scenes import SceneBundle

__all__ = [
    "ColumnResult",
    "ScanContext",
    "ScanPlan",
    "check_scan",
    "children",
    "column_seeds",
    "default_workers",
    "keep_freed_memory",
    "plan_scan",
    "run_columns",
    "simulate_column",
]


# ----------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class ScanPlan:
    """Where each column and row of the frame looks.

    Attributes
    ----------
    pattern : str
        ``line`` or ``raster`` (module docstring).
    n_rows, n_cols : int
        Frame shape [-].
    azimuth_rad : (n_cols,) float
        Column centres, positive to the right [rad].
    elevation_rad : (n_rows,) float
        Row centres, positive up, row 0 on top [rad]. For ``line`` the rows
        are the receiver's macro-pixels, whose actual centre rays are traced.
    cycles : int
        Laser cycles per position [-].
    """

    pattern: str
    n_rows: int
    n_cols: int
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    cycles: int

    @property
    def positions(self) -> int:
        """Scan positions per frame: columns for ``line``, columns x rows for ``raster``."""
        return self.n_cols if self.pattern == "line" else self.n_cols * self.n_rows


def _centres(fov_rad: float, res_rad: float, n: int) -> np.ndarray:
    return -0.5 * fov_rad + (np.arange(n) + 0.5) * res_rad


def plan_scan(config: Config) -> ScanPlan:
    """The frame of the ``[scan]`` section (shape and pointing), checked against the instrument.

    Raises
    ------
    ConfigError
        A line scan whose rows differ from the receiver's macro-pixels, a line
        laser without a fan, a raster with more than one macro-pixel, or a scan
        that does not fit the laser's repetition rate.
    """
    scan, receiver, laser = config.scan, config.receiver, config.laser
    n_rows, n_cols = scan.n_rows, scan.n_cols
    n_macro = (receiver.sensor_rows // receiver.macro_size) * (
        receiver.sensor_cols // receiver.macro_size
    )
    if scan.pattern == "line":
        from spadscan.build import check_line_illumination

        check_line_illumination(config)
        if n_rows != n_macro:
            raise ConfigError(
                f"scan.fov_y_deg / scan.res_y_deg = {n_rows} rows, but the line lights the "
                f"receiver's column of {n_macro} macro-pixels (receiver.sensor_rows / macro_size)"
            )
        positions = n_cols
    else:
        if n_macro != 1:
            raise ConfigError(
                f"scan.pattern = 'raster' points one macro-pixel at a time; the "
                f"receiver has {n_macro} (receiver.sensor_rows/cols, macro_size)"
            )
        positions = n_cols * n_rows
    if scan.frame_rate_hz > 0.0:
        needed = positions * scan.cycles_per_position * scan.frame_rate_hz
        if needed > laser.rep_rate_hz * (1.0 + 1e-12):
            raise ConfigError(
                f"the scan does not fit the laser: {positions} positions x "
                f"{scan.cycles_per_position} cycles (scan.cycles_per_position) x "
                f"{scan.frame_rate_hz:g} fps (scan.frame_rate_hz) = {needed / 1e3:.6g} kHz "
                f"> laser.rep_rate_hz = {laser.rep_rate_hz / 1e3:.6g} kHz"
            )
    return ScanPlan(
        pattern=scan.pattern,
        n_rows=n_rows,
        n_cols=n_cols,
        azimuth_rad=_centres(scan.fov_x_rad, scan.res_x_rad, n_cols),
        elevation_rad=-_centres(scan.fov_y_rad, scan.res_y_rad, n_rows),
        cycles=scan.cycles_per_position,
    )


def check_scan(config: Config) -> tuple[ScanPlan, tuple[str, ...]]:
    """Everything checkable before any work: the TDC window and the plan. Returns both."""
    from tdc import check_window_in_period

    check_window_in_period(config.tdc.window_s, config.laser.period_s)
    return plan_scan(config), resolve_architectures("all")


def column_seeds(seed: int, n_cols: int) -> list[np.random.SeedSequence]:
    """One ``SeedSequence`` per column, from the root ``seed`` (module docstring)."""
    return children(np.random.SeedSequence(seed), n_cols)


def children(ss: np.random.SeedSequence, n: int) -> list[np.random.SeedSequence]:
    """The first ``n`` children of ``ss``, as ``ss.spawn(n)`` on a fresh ``ss`` gives them.

    Unlike ``spawn`` this does not advance ``ss``'s counter, so simulating a
    column twice from the same ``SeedSequence`` gives the same numbers.
    """
    return [
        np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, i), pool_size=ss.pool_size)
        for i in range(n)
    ]


# ----------------------------------------------------------------------------- one column
@dataclass(frozen=True, eq=False)
class ColumnResult:
    """Everything one column of the frame produced (arrays over its ``n_rows`` rows).

    Attributes
    ----------
    index : int
        Column ``j``.
    truth : dict of str to ndarray
        ``range_m``, ``reflectivity``, ``object_id``, ``incidence_rad`` of the
        centre rays (NaN / -1 for sky).
    direction : (n_rows, 3) float
        Unit centre-ray directions in the scene frame.
    origin : (n_rows, 3) float
        Centre-ray origins (the pupil) in the scene frame [m].
    range_m, intensity, valid, snr : dict of str to ndarray
        Depth estimate per architecture (``range_m`` NaN where invalid).
    signal_photons_per_cycle : (n_rows,) float
        Detected signal photons per cycle per macro-pixel (before dead time).
    signal_photons_per_spad : (n_rows, macro_size**2) float
        The same per SPAD of each macro-pixel (row-major within it).
    histograms : dict of str to ndarray, optional
        (n_rows, n_bins) counts per architecture, when kept.
    avalanches : int
        Avalanches (SPAD output pulses, every cause) of the column.
    rays_traced : int
    elapsed_s : dict of str to float
        CPU-thread wall time per stage (raycast, optics, detector_tdc, depth).
    """

    index: int
    truth: dict[str, np.ndarray]
    direction: np.ndarray
    origin: np.ndarray
    range_m: dict[str, np.ndarray]
    intensity: dict[str, np.ndarray]
    valid: dict[str, np.ndarray]
    snr: dict[str, np.ndarray]
    signal_photons_per_cycle: np.ndarray
    signal_photons_per_spad: np.ndarray
    histograms: dict[str, np.ndarray] | None
    avalanches: int
    rays_traced: int
    elapsed_s: dict[str, float] = field(default_factory=dict)


@dataclass(eq=False)
class ScanContext:
    """What every column shares (read-only once built): config, plan, scene, instrument."""

    config: Config
    plan: ScanPlan
    bundle: SceneBundle
    architectures: tuple[str, ...]
    keep_histograms: bool = False
    instrument: Instrument | None = None
    _row_order: np.ndarray | None = None
    # processes compiling kernels into numba's cache for a cold first column
    # (spadscan.jit_cache): joined before its chain runs, so it loads their kernels
    # instead of compiling the same ones beside them
    compile_helpers: list[Any] = field(default_factory=list)

    @classmethod
    def build(
        cls, config: Config, bundle: SceneBundle, *, keep_histograms: bool = False
    ) -> ScanContext:
        from spadscan.build import instrument_from_config

        plan, names = check_scan(config)
        keep_freed_memory()  # before the workers fork: they inherit it
        single = config.replace("numerics", threads=1)  # parallel over columns instead
        ctx = cls(single, plan, bundle, names, keep_histograms)
        _ = ctx.chain_params  # made once, before the workers fork
        if plan.pattern == "line":
            ctx.instrument = instrument_from_config(single)
            ctx._row_order = _rows_by_elevation(ctx.instrument)
            _ = ctx.line_beam  # made once, before the workers fork
            _ = ctx.instrument.image_blur_m
            if single.numerics.line_background == "adaptive":
                from raycast.estimator import background_quadrature

                # the per-SPAD background's rays, once
                background_quadrature(ctx.instrument, single.numerics.background_levels)
            elif single.numerics.line_background == "coverage":
                from raycast.coverage import prepare_coverage

                prepare_coverage(bundle.scene, ctx.instrument)  # once, before the fork
        return ctx

    @functools.cached_property
    def chain_params(self) -> ChainParams:
        """The chain's SPAD, TDC and depth parameters (``spadscan.chain.ChainParams``)."""
        return ChainParams.from_config(self.config)

    @functools.cached_property
    def line_beam(self) -> Any:
        """The line laser in the instrument frame (``spadscan.build.line_beam_from_config``)."""
        from spadscan.build import line_beam_from_config

        assert self.instrument is not None
        return line_beam_from_config(self.config, self.instrument)


def keep_freed_memory() -> bool:
    """Let glibc's malloc keep freed blocks for reuse instead of returning them to the OS.

    Every column allocates and frees the same tens of MB (avalanches, edges,
    histograms). With glibc's defaults, blocks above the mmap threshold go
    back to the kernel on free and the next column page-faults them in anew;
    raising the mmap and trim thresholds (``mallopt``, glibc's documented
    tunables M_MMAP_THRESHOLD = -3, M_TRIM_THRESHOLD = -1, M_TOP_PAD = -2)
    keeps them in the heap. Measured on the automotive street column: 34.7 ->
    32.7 ms single-threaded, 23.1 -> 21.0 ms per column on two workers. A
    no-op (False) where the C library is not glibc. Memory stays bounded by
    the peak of one column per process.
    """
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    ok = True
    for param, value in ((-3, 1 << 30), (-1, 1 << 30), (-2, 64 << 20)):
        ok &= bool(mallopt(ctypes.c_int(param), ctypes.c_int(value)))
    return ok


def _rows_by_elevation(instrument: Instrument) -> np.ndarray:
    """Macro-pixel index of each frame row, top row first (most negative y = up)."""
    from raycast.estimator import centre_rays

    _o, d = centre_rays(instrument)
    return np.argsort(d[:, 1], kind="stable")


def _position(
    ctx: ScanContext,
    instrument: Instrument,
    beam: Any,
    pose: Any,
    ss: np.random.SeedSequence,
    timer: StageTimer,
) -> tuple[OpticalResponse, np.ndarray, ChainResult]:
    """One scan position: trace, then the chain (flux, one avalanche stream into every TDC, depth).

    Returns the response, the detected signal photons per cycle of every SPAD
    as (n_macro, macro_size**2) (row-major inside each macro-pixel) and the chain's result.
    """
    from raycast.estimator import trace_position

    config = ctx.config
    trace_ss, detector_ss = children(ss, len(STAGES))
    with timer.stage("raycast", ctx.plan.pattern):
        response = trace_position(
            ctx.bundle.scene,
            instrument,
            rays=config.numerics.rays,
            rng=np.random.default_rng(trace_ss),
            max_bounces=config.numerics.max_specular_bounces,
            forward_rays=0,
            illumination=beam,
            pose=pose,
            # a line column has ~5 rays per SPAD: each SPAD's background from the
            # adaptive quadrature of its image (raycast.estimator.adaptive_background)
            # or, by choice, the cheaper ratio estimator
            background=config.numerics.line_background if ctx.plan.pattern == "line" else "rays",
            background_levels=config.numerics.background_levels,
        )
    flux = flux_from_response(response, config, timer)
    while ctx.compile_helpers:
        ctx.compile_helpers.pop().join()
    chain = run_chain(
        flux,
        ctx.chain_params,
        ctx.architectures,
        ctx.plan.cycles,
        np.random.default_rng(detector_ss),
        threads=1,
        count_causes=False,  # the frame reports only the total (RunStats); saves ~1 %
        timer=timer,
    )
    layout = flux.layout
    per_spad = detected_signal_photons_per_spad(flux, config)
    # SPADs of each macro-pixel, row-major inside it
    rc = layout.spad_rc
    order = np.lexsort((rc[:, 1], rc[:, 0], layout.macro_of_spad))
    signal = per_spad[order].reshape(layout.n_macro, -1)
    return response, signal, chain


def simulate_column(ctx: ScanContext, j: int, ss: np.random.SeedSequence) -> ColumnResult:
    """Column ``j`` of the frame (module docstring), from its own ``SeedSequence``."""
    from raycast.estimator import centre_rays
    from raycast.geometry import Pose
    from spadscan.build import instrument_from_config

    plan = ctx.plan
    names = ctx.architectures

    def positions() -> Iterator[tuple[Instrument, Any, Any, np.random.SeedSequence, np.ndarray]]:
        """Per position: instrument, beam, pose, seeds, the macro-pixel of each of its rows."""
        if plan.pattern == "line":  # one position: the column's 30 macro-pixels, top row first
            assert ctx.instrument is not None and ctx._row_order is not None
            pose = Pose.azimuth_elevation(float(plan.azimuth_rad[j]))
            yield ctx.instrument, ctx.line_beam, pose, ss, ctx._row_order
            return
        for i, seeds in enumerate(children(ss, plan.n_rows)):  # one position per row
            angles = (float(plan.azimuth_rad[j]), float(plan.elevation_rad[i]))
            yield instrument_from_config(ctx.config, angles), None, None, seeds, _FIRST

    timer = StageTimer()
    parts = []
    for instrument, beam, pose, seeds, rows in positions():
        response, signal, chain = _position(ctx, instrument, beam, pose, seeds, timer)
        parts.append(_Part(rows, response, signal, chain, *centre_rays(instrument, pose)))

    def frame_rows(arrays: Iterable[Any]) -> np.ndarray:
        """Each position's array (one per part) at that position's rows, along the frame's rows."""
        if len(parts) == 1:  # a line column: one position (no concatenation, 23 per column)
            (a,) = arrays
            return np.asarray(a)[parts[0].rows]
        return np.concatenate([np.asarray(a)[p.rows] for a, p in zip(arrays, parts, strict=True)])

    out_truth = {
        key: frame_rows(getattr(p.response.truth, key) for p in parts)
        for key in ("range_m", "reflectivity", "object_id", "incidence_rad")
    }
    est = {
        key: {n: frame_rows(getattr(p.chain.depth[n], key) for p in parts) for n in names}
        for key in ("range_m", "intensity", "valid", "snr")
    }
    hist = (
        {n: frame_rows(p.chain.histograms[n].counts for p in parts) for n in names}
        if ctx.keep_histograms
        else None
    )
    signal_rows = frame_rows(p.signal for p in parts)
    origin = frame_rows(p.origin for p in parts)
    direction = frame_rows(p.direction for p in parts)
    valid = {n: np.asarray(est["valid"][n], bool) for n in names}
    range_m = {n: np.where(valid[n], est["range_m"][n], np.nan) for n in names}
    return ColumnResult(
        index=j,
        truth=out_truth,
        direction=direction,
        origin=origin,
        range_m=range_m,
        intensity=est["intensity"],
        valid=valid,
        snr=est["snr"],
        signal_photons_per_cycle=signal_rows.sum(axis=1),
        signal_photons_per_spad=signal_rows,
        histograms=hist,
        avalanches=sum(p.chain.avalanches for p in parts),
        rays_traced=sum(int(p.response.rays_traced) for p in parts),
        elapsed_s=dict(timer.elapsed_s),
    )


_FIRST = np.zeros(1, dtype=np.intp)  # a raster position's one macro-pixel


class _Part(NamedTuple):
    """One position of a column: the macro-pixel of each of its frame rows, and what it gave."""

    rows: np.ndarray
    response: OpticalResponse
    signal: np.ndarray
    chain: ChainResult
    origin: np.ndarray
    direction: np.ndarray


# what a forked worker process inherited: the context and the per-column hook
_FORKED: tuple[ScanContext, Callable[[ColumnResult], Any] | None] | None = None


def _forked_init(parent_pid: int) -> None:
    """Worker start: die with the parent (``spadscan.workers.worker_init``); drop the

    inherited Embree scenes and thread pools (their threads stayed in the parent);
    each process builds its own."""
    from raycast._embree import executor
    from spadscan.workers import worker_init

    worker_init(parent_pid)

    executor.cache_clear()
    assert _FORKED is not None
    ctx = _FORKED[0]
    for obj in (ctx.bundle.scene, ctx.instrument):
        if obj is not None:
            obj.__dict__.pop("embree", None)


def _column_and_hook(
    ctx: ScanContext, hook: Callable[[ColumnResult], Any] | None, j: int, ss: np.random.SeedSequence
) -> ColumnResult:
    col = simulate_column(ctx, j, ss)
    if hook is not None:
        hook(col)
    return col


def _forked_column(j: int, ss: np.random.SeedSequence) -> ColumnResult:
    assert _FORKED is not None
    return _column_and_hook(*_FORKED, j, ss)


def _executor(
    ctx: ScanContext, workers: int, backend: str, hook: Callable[[ColumnResult], Any] | None
) -> Any:
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    if backend == "thread":
        threads = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="spadscan-column")
        return threads, lambda j, ss: threads.submit(_column_and_hook, ctx, hook, j, ss)
    if backend != "process":
        raise ValueError(f"backend {backend!r}: expected 'thread' or 'process'")
    import multiprocessing
    import os

    global _FORKED
    _FORKED = (ctx, hook)  # inherited by fork: no pickling of scene, instrument or numba code
    pool = ProcessPoolExecutor(
        max_workers=workers,
        initializer=_forked_init,
        initargs=(os.getpid(),),
        mp_context=multiprocessing.get_context("fork"),
    )
    return pool, lambda j, ss: pool.submit(_forked_column, j, ss)


def run_columns(
    ctx: ScanContext,
    columns: Sequence[int],
    seeds: Sequence[np.random.SeedSequence],
    *,
    workers: int,
    on_done: Callable[[ColumnResult], None],
    backend: str = "process",
    in_worker: Callable[[ColumnResult], Any] | None = None,
) -> None:
    """Simulate ``columns`` on ``workers`` workers, calling ``on_done`` as each finishes.

    ``backend`` is ``process`` (forked worker processes that inherit the
    context: no GIL between the columns' Python-level work) or ``thread``.
    ``in_worker`` runs on the worker right after a column (saving it: the
    calling process stays free); ``on_done`` runs on the calling thread, in
    completion order. An exception
    in a column (or in ``on_done``, e.g. Ctrl-C) cancels the columns not yet
    started and propagates; the columns already handed to ``on_done`` stay done.
    The results do not depend on the backend or the worker count.
    """
    from concurrent.futures import FIRST_COMPLETED, wait

    columns = list(columns)
    if workers <= 1 or len(columns) <= 1:
        for j in columns:
            on_done(_column_and_hook(ctx, in_worker, j, seeds[j]))
        return
    pool, submit = _executor(ctx, workers, backend, in_worker)
    pending: set[Any] = set()
    it = iter(columns)
    depth = 2 * workers  # columns in flight: memory stays flat with frame size
    finished = False
    try:
        for j in it:
            pending.add(submit(j, seeds[j]))
            if len(pending) >= depth:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=lambda f: f.result().index):
                on_done(fut.result())
            for j in it:
                pending.add(submit(j, seeds[j]))
                if len(pending) >= depth:
                    break
        finished = True
    finally:
        for fut in pending:
            fut.cancel()
        if finished or backend == "thread":
            pool.shutdown(wait=True, cancel_futures=True)
        else:  # an error or Ctrl-C: the columns in flight would be thrown away anyway
            from spadscan.workers import stop_workers

            stop_workers(pool)


def default_workers() -> int:
    """Workers for the columns: one per core [-]."""
    import os

    return max(
        1,
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1),
    )
