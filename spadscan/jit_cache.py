"""Is numba's on-disk cache of a command's kernels filled? (issue 15: the first run).

Every kernel is ``@njit(cache=True)``: the first run compiles it (tens of
seconds for a whole scan), later runs load it from ``__pycache__`` beside the
module (or ``NUMBA_CACHE_DIR``). :func:`cold_kernels` names the kernels of
some modules whose cache holds nothing valid for the current source, so a
command can tell the user why its first run waits, and a scan can compile once
in the parent before it forks its workers (which otherwise each compile the
same kernels, side by side), with :func:`compile_tdc_ahead` compiling the TDC
kernels on the other core meanwhile.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterable
from typing import Any, TextIO

__all__ = [
    "CompileWatch",
    "cold_kernels",
    "compile_estimate_s",
    "compile_detector_ahead",
    "compile_scan_ahead",
    "compile_tdc_ahead",
    "note_compiling",
    "stop_helpers",
    "SCAN_KERNELS",
    "SPAD_KERNELS",
    "RAY_KERNELS",
]

# The entry kernels a command calls (module.function; the helpers they call are compiled
# into them), and about the seconds each module's take to compile cold for the default scan
# on a quiet 2-core machine (issue 15: benchmarks/bench_command.py; ~1.4x that at load 5).
RAY_KERNELS = tuple(
    f"raycast._kernels.{k}"
    for k in (
        "add_visible",
        "backward_bounce",
        "landed_sums",
        "pupil_rays",
        "start_paths",
        "trace_step",
    )
)
SPAD_KERNELS = (
    *(
        f"detector._kernels.{k}"
        for k in ("advance", "background_batch", "jitter_block", "_fill_source_table")
    ),
    "detector._sfc64.fill",
)  # laser off (spadscan spad); a laser's pulse adds fold_signal
SCAN_KERNELS = (
    *RAY_KERNELS,
    # the scan's per-SPAD background quadrature (raycast.estimator.adaptive_background)
    "raycast._kernels.background_bounce",
    "raycast._kernels.probe_cells",
    "raycast._kernels.tree_level",
    "optics.photon_flux._deposit_convolve",
    "optics.photon_flux._rows",
    *SPAD_KERNELS,
    "detector._kernels.fold_signal",
    *(
        f"tdc._kernels.{k}"
        for k in (
            "coincidence_hist",
            "first_photon_hist",
            "group_edges",
            "multi_event_hist",
            "or_rising_edges",
            "peak_rows",
            # the SST level count with no skew (tdc._kernels.sst_level_hist, a Python
            # dispatch: the skewed count compiles when used; the saturation sweep is
            # compiled by the TDC helper but not listed, as a config that cannot
            # saturate never compiles it)
            "_runs_uniform",
            "_runs_exact",
            "_level_rows_unsaturated",
        )
    ),
)
# (tdc._kernels.pairwise_sum has an explicit signature: it compiles, or loads, on import)
# CPU-s to compile each module's kernels for one cold column in one process, numba's own
# implementations they call included (`bench_command.py --compile-profile`, s24 final,
# load 1.1: detector 8.0 + its _sfc64 0.3, raycast 7.7, tdc 7.0, optics 1.2), rounded up
_COMPILE_S = {
    "raycast._kernels": 8.0,
    "optics.photon_flux": 1.5,
    "detector._kernels": 8.5,
    "tdc._kernels": 7.0,
}


def _cached(dispatcher: Any) -> bool:
    """True if the dispatcher's on-disk index holds an entry for the current source."""
    cache_file = getattr(dispatcher._cache, "_cache_file", None)
    if cache_file is None:  # a NullCache: nothing to load, nothing to say
        return True
    try:
        return bool(cache_file._load_index())
    except Exception:  # an unreadable index is as good as none
        return False


def cold_kernels(kernels: Iterable[str]) -> list[str]:
    """The ``kernels`` (``module.function``) the next call would compile, not load from cache.

    A kernel that has already run in this process (it has signatures) is not
    cold whatever its cache says.

    >>> cold_kernels([]) == []
    True
    """
    cold = []
    for qualified in kernels:
        module_name, _, name = qualified.rpartition(".")
        d = getattr(importlib.import_module(module_name), name)
        if getattr(d, "_cache", None) is not None and not d.signatures and not _cached(d):
            cold.append(qualified)
    return cold


def compile_estimate_s(cold: Iterable[str]) -> float:
    """About the seconds one process takes to compile ``cold`` (``module.function``) [s].

    The sum of the measured figures of their modules (``_COMPILE_S``; 5 s for another).

    >>> compile_estimate_s(["tdc._kernels.group_edges", "tdc._kernels.peak_rows"])
    7.0
    """
    modules = {c.rpartition(".")[0] for c in cold}
    return sum(_COMPILE_S.get(m, 5.0) for m in modules)


def _note_line(seconds: float) -> str:
    return (
        f"spadscan: compiling numba kernels (first run only, ~{seconds:.0f} s; "
        "`spadscan compile` does it ahead, once after installing)..."
    )


def note_compiling(kernels: Iterable[str], stream: TextIO | None = None) -> bool:
    """Print one line on ``stream`` (stderr) if some of ``kernels`` will be compiled.

    Returns whether any were cold. The estimate adds the measured compile time
    of each module with a cold kernel. This is the look ahead (a kernel with no
    cached entry at all); a kernel cached for other argument types reads as warm
    here, and :class:`CompileWatch` says so when numba actually compiles it.
    """
    cold = cold_kernels(kernels)
    if not cold:
        return False
    print(_note_line(compile_estimate_s(cold)), file=stream or sys.stderr, flush=True)
    return True


class CompileWatch:
    """numba's compilations while a command runs: counted, and announced as they start.

    :func:`note_compiling` looks ahead in the cache's index, which cannot know the
    argument types a command will call a kernel with: a kernel cached for other
    types reads as warm, and compiled without a word. This listens to numba's own
    ``numba:compile`` event, sent only when numba compiles (a signature that is not
    in memory nor in the on-disk cache; a load from the cache sends none), so the
    line is printed exactly when a compilation starts, once per command: the count
    and the "said" flag live in shared memory that forked workers and helpers
    inherit, so whichever process compiles first says it and the others stay quiet.

    Parameters
    ----------
    stream : text stream, optional
        Where the line goes [stderr]; None with ``say=False``.
    say : bool
        Print the line at the first compilation (False: only count).
    said : bool
        The line was already printed (by :func:`note_compiling`).
    """

    def __init__(self, stream: TextIO | None = None, *, say: bool = True, said: bool = False):
        import multiprocessing

        self.stream = stream
        self.say = say
        # [compilations of entry kernels, line printed]; a lock shared with forked children
        self._shared = multiprocessing.Array("i", [0, int(said)])
        self._listener: Any = None

    @property
    def compiled(self) -> int:
        """Entry kernels numba compiled (not loaded) since :meth:`start`, in every process."""
        return int(self._shared[0])

    def start(self) -> CompileWatch:
        import numba.core.event as ev

        shared, watch = self._shared, self
        depth = [0]  # per process: nested compilations (a kernel's helpers) count in it

        class _Listener(ev.Listener):
            def on_start(self, event: ev.Event) -> None:
                depth[0] += 1
                if depth[0] > 1 or not watch.say:
                    return
                with shared.get_lock():
                    if shared[1]:
                        return
                    shared[1] = 1
                func = getattr(event.data["dispatcher"], "py_func", None)
                module = getattr(func, "__module__", "")
                print(
                    _note_line(compile_estimate_s([f"{module}.x"])),
                    file=watch.stream or sys.stderr,
                    flush=True,
                )

            def on_end(self, event: ev.Event) -> None:
                depth[0] -= 1
                if depth[0] == 0:
                    with shared.get_lock():
                        shared[0] += 1

        self._listener = _Listener()
        ev.register("numba:compile", self._listener)
        return self

    def stop(self) -> None:
        """Stop listening (in this process; a forked child's copy dies with it)."""
        if self._listener is not None:
            import numba.core.event as ev

            ev.unregister("numba:compile", self._listener)
            self._listener = None

    def __enter__(self) -> CompileWatch:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _compile_tdc(
    parent_pid: int, params: Any, names: tuple[str, ...], layout: Any, period_s: float
) -> None:
    """Run every architecture and the depth on a few synthetic avalanches (a helper process)."""
    import numpy as np

    from spadscan.workers import worker_init

    worker_init(parent_pid)  # dies with the parent, ignores Ctrl-C

    import tdc
    from detector.events import EVENT_DTYPE, Events

    rng = np.random.default_rng(0)
    n_cycles, per_cycle = 4, 4 * layout.n_spad
    data = np.zeros(n_cycles * per_cycle, EVENT_DTYPE)
    data["cycle"] = np.repeat(np.arange(n_cycles), per_cycle)
    data["spad"] = rng.integers(0, layout.n_spad, data.shape[0])
    data["t_s"] = rng.random(data.shape[0]) * period_s
    data["t_s"][0] = 0.0  # on a sample tie: the SST's exact count (_runs_exact) compiles too
    # every SPAD high at once in cycle 0: where a macro-pixel has more SPADs than the SST's
    # top level, its saturation sweep (_level_rows_swept) compiles too; the default frame
    # needs it since its far street got brighter (s24)
    data["spad"][1 : 1 + layout.n_spad] = np.arange(layout.n_spad)
    data["t_s"][1 : 1 + layout.n_spad] = 0.5 * period_s
    data["cause"] = rng.integers(0, 5, data.shape[0])
    data["pulse_width_s"] = params.spad.dead_time_s
    data = data[np.lexsort((data["t_s"], data["cycle"]))]
    acc = tdc.HistogramAccumulator(params.tdc, list(names))
    acc(Events(data, n_cycles, period_s, layout, 0))
    for hist in acc.histograms().values():
        tdc.estimate_depth(hist, params.depth)


def compile_tdc_ahead(params: Any, names: tuple[str, ...], layout: Any, period_s: float) -> Any:
    """Compile the TDC and depth kernels into numba's cache in a forked helper process.

    On a cold cache a scan compiles its first column in the parent, stage after
    stage (trace, flux, SPADs, then the TDCs: about 40 % of the compile time);
    meanwhile this helper compiles the TDCs on the other core and writes them
    to the cache, so the parent loads them when it gets there. Returns the
    process (join it), or None where forking is not available or this process
    is daemonic (a dask worker's: it may not start children). Any failure of
    the helper costs nothing but the time it saves: the parent compiles then.
    """
    import multiprocessing as mp
    import os

    if mp.current_process().daemon:  # a dask worker, say: it may start no children
        return None
    try:
        ctx = mp.get_context("fork")
    except ValueError:
        return None
    args = (os.getpid(), params, names, layout, period_s)
    proc = ctx.Process(target=_compile_tdc, args=args, daemon=True)
    proc.start()
    return proc


def _compile_detector(parent_pid: int, spad: Any, layout: Any, period_s: float) -> None:
    """Run the SPAD Monte-Carlo for two cycles of a small synthetic flux (a helper process).

    The flux has the row form with a signal, as ``optics.photon_flux`` gives
    it, so every kernel of a column's detector stage (``source_table``,
    ``fold_signal``, ``background_batch``, ``jitter_block``, ``advance``)
    compiles with the argument types the column will call it with.
    """
    import numpy as np

    from spadscan.workers import worker_init

    worker_init(parent_pid)  # dies with the parent, ignores Ctrl-C

    import detector
    from optics.flux import PhotonFlux

    n_rows, n_t = 4, 8
    flux = PhotonFlux(
        layout=layout,
        t0_s=np.zeros(n_rows),
        dt_s=period_s / (4 * n_t),
        signal_rate_cps=np.full((n_rows, n_t), 1e8),
        background_rate_cps=np.full(layout.n_spad, 1e6),
        period_s=period_s,
        row_spad=np.arange(n_rows, dtype=np.int64),
    )
    detector.simulate(flux, spad, n_cycles=2, rng=np.random.default_rng(0), threads=1)


def compile_detector_ahead(spad: Any, layout: Any, period_s: float) -> Any:
    """Compile the detector kernels into numba's cache in a forked helper process.

    The companion of :func:`compile_tdc_ahead`: while the parent compiles the
    tracer and the optics for its first column, this helper compiles the SPAD
    Monte-Carlo (~15 s of the ~50 s) so that the parent loads it from the cache
    when its column gets there. Returns the process, or None without fork or
    in a daemonic process.
    """
    import multiprocessing as mp
    import os

    if mp.current_process().daemon:  # as in compile_tdc_ahead
        return None
    try:
        ctx = mp.get_context("fork")
    except ValueError:
        return None
    proc = ctx.Process(
        target=_compile_detector, args=(os.getpid(), spad, layout, period_s), daemon=True
    )
    proc.start()
    return proc


def compile_scan_ahead(config: Any, architectures: tuple[str, ...]) -> list[Any]:
    """Start both helpers of a scan's cold first run, from its config alone.

    :func:`compile_detector_ahead` and :func:`compile_tdc_ahead` need the chain's
    parameters, the SPAD array's layout and the laser period, not the traced
    instrument: a scan starts them before it loads its scene and builds its
    instrument (which compile the tracer's kernels in this process), so the other
    core compiles from the command's first second on (issue 15). The layout is the
    receiver's SPAD grid as ``raycast.instrument.build_instrument`` makes it; the
    kernels' argument types do not depend on its sizes. Returns the started
    processes (none where forking is not available or in a daemonic process,
    such as a sweep's dask worker, which then compiles in its own column).
    """
    from raycast.sensor import SensorLayout
    from spadscan.chain import ChainParams

    receiver = config.receiver
    layout = SensorLayout(
        n_rows=receiver.sensor_rows,
        n_cols=receiver.sensor_cols,
        pitch_m=config.spad.pitch_m,
        macro_size=receiver.macro_size,
    )
    params = ChainParams.from_config(config)
    period_s = 1.0 / config.laser.rep_rate_hz
    helpers = [
        compile_detector_ahead(params.spad, layout, period_s),
        compile_tdc_ahead(params, architectures, layout, period_s),
    ]
    return [h for h in helpers if h is not None]


def stop_helpers(helpers: list[Any]) -> None:
    """End the helpers of :func:`compile_scan_ahead` (done by now, or their work is moot)."""
    while helpers:
        helper = helpers.pop()
        helper.terminate()
        helper.join()
