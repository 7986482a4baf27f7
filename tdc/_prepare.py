"""Events -> the SPAD-output rising edges of each macro-pixel, in time order.

Every architecture starts from the same preparation: times normalised to
``0 <= t_s < period`` (jitter can push an avalanche across a cycle border),
events grouped by macro-pixel in time order, and each SPAD's output pulse
built as the union of its avalanche pulses (:func:`tdc._kernels.spad_output_edges`).
The result is cached per ``Events`` object (weakly), so the four
architectures of one run prepare once. Cycles are counted from
``Events.first_cycle``, so a chunk of a stream (``detector.iter_events``)
prepares like a run of its own; :class:`tdc.HistogramAccumulator` carries the
converter states from one chunk to the next.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from tdc import _kernels
from tdc.registry import check_window_in_period

if TYPE_CHECKING:
    from detector.events import Events
    from tdc.histogram import Histogram
    from tdc.registry import WindowParams

__all__ = ["Prepared", "prepare", "run_once"]


@dataclass(frozen=True, eq=False)
class Prepared:
    """SPAD-output rising edges grouped by macro-pixel (edges of macro ``m`` are
    ``starts[m]:starts[m+1]``), in time order.

    Attributes
    ----------
    starts : (n_macro + 1,) int64
    cyc : (n_edges,) int64
        Laser cycle of each edge, counted from ``Events.first_cycle``.
    ts : (n_edges,) float64
        Time within the cycle, in [0, period) [s].
    t_abs : (n_edges,) float64
        ``cyc * period + ts`` [s].
    dur : (n_edges,) float64
        Duration of the SPAD output pulse the edge starts (merged) [s].
    n_events : int
        Avalanches in the input.
    n_cycles : int
    period_s : float
    n_macro : int
    max_spads_per_macro : int
    """

    starts: np.ndarray
    cyc: np.ndarray
    ts: np.ndarray
    t_abs: np.ndarray
    dur: np.ndarray
    n_events: int
    n_cycles: int
    period_s: float
    n_macro: int
    max_spads_per_macro: int


_CACHE: weakref.WeakKeyDictionary[Events, Prepared] = weakref.WeakKeyDictionary()


def prepare(events: Events) -> Prepared:
    """Prepare (or fetch from the cache) the rising edges of ``events``; see the module doc."""
    try:
        return _CACHE[events]
    except (KeyError, TypeError):
        pass
    prep = _prepare(events)
    try:
        _CACHE[events] = prep
    except TypeError:  # not weak-referenceable: no caching
        pass
    return prep


def run_once(module: ModuleType, p: WindowParams, events: Events) -> Histogram:
    """An architecture's one-shot call: its streaming form (``module``) over one block.

    The one definition of what ``first_photon(events, p)`` and its siblings do:
    check the window, then ``new_state``, ``step``, ``finish``, so that a whole
    run and a stream of chunks (``tdc.architectures``) cannot drift apart.
    """
    check_window_in_period(p.window_s, events.period_s)
    prep = prepare(events)
    state = module.new_state(p, prep)
    return module.finish(module.step(prep, p, state), p, prep.n_cycles, state)


_SCRATCH = threading.local()
_SCRATCH_KEEP = 1 << 20  # rows (32 MiB): a larger block is made for its call and let go


def _scratch_rows(n: int) -> np.ndarray:
    """This thread's (>= n, 4) int64 scratch for ``group_edges``, grown as needed.

    Reused from call to call: a fresh block per call made glibc hand the freed
    memory back to the system and fault it in again on the next call (3x slower
    ``group_edges`` from ~140 000 events up, ``_kernels.group_edges``). A chunk
    of a stream (the scan's columns: up to ~200 000 events) stays far below
    ``_SCRATCH_KEEP``; a one-shot call on a larger run gets a block of its own,
    so no thread keeps more than 32 MiB.
    """
    if n > _SCRATCH_KEEP:
        return np.empty((n, 4), np.int64)
    rows = getattr(_SCRATCH, "rows", None)
    if rows is None or rows.shape[0] < n:
        grown = 0 if rows is None else rows.shape[0] * 5 // 4
        rows = np.empty((min(max(n, 1024, grown), _SCRATCH_KEEP), 4), np.int64)
        _SCRATCH.rows = rows
    return rows


def _prepare(events: Events) -> Prepared:
    data = events.data
    period = float(events.period_s)
    macro_of_spad = np.asarray(events.layout.macro_of_spad, dtype=np.int64)
    n_macro = int(events.layout.n_macro)
    n_spad = macro_of_spad.shape[0]
    first = int(getattr(events, "first_cycle", 0))
    counts = np.bincount(macro_of_spad, minlength=n_macro)
    max_spads = int(counts.max()) if counts.size else 0
    status, starts, cyc, ts, t_abs, dur = _kernels.group_edges(
        np.asarray(data["cycle"], dtype=np.int64),
        np.asarray(data["spad"]),
        np.asarray(data["t_s"], dtype=np.float64),
        np.asarray(data["pulse_width_s"], dtype=np.float64),
        first,
        period,
        macro_of_spad,
        n_macro,
        _scratch_rows(int(data.shape[0])),
    )
    if status == 2:
        raise ValueError(f"Events.spad outside the layout's {n_spad} SPADs")
    if status == 1:  # not in contract order: sort, then the same steps in numpy
        starts, cyc, ts, t_abs, dur = _prepare_unordered(
            data, first, period, macro_of_spad, n_macro
        )
    return Prepared(
        starts=starts,
        cyc=cyc,
        ts=ts,
        t_abs=t_abs,
        dur=dur,
        n_events=int(data.shape[0]),
        n_cycles=int(events.n_cycles),
        period_s=period,
        n_macro=n_macro,
        max_spads_per_macro=max_spads,
    )


def _prepare_unordered(
    data: np.ndarray, first: int, period: float, macro_of_spad: np.ndarray, n_macro: int
) -> tuple[np.ndarray, ...]:
    """``group_edges`` for events out of (cycle, t_s) order (not the contract; kept general)."""
    n_spad = macro_of_spad.shape[0]
    spad = np.asarray(data["spad"], dtype=np.int64)
    # cycles relative to the first cycle of this chunk of a stream (0 for a whole run)
    cyc = np.asarray(data["cycle"], dtype=np.int64) - first
    ts = np.asarray(data["t_s"], dtype=np.float64).copy()
    width = np.asarray(data["pulse_width_s"], dtype=np.float64)
    # jitter may leave t_s outside [0, period): move such events to the cycle they fall in
    shift = np.floor(ts / period).astype(np.int64)
    if np.any(shift):
        cyc += shift
        ts -= shift * period
        np.clip(ts, 0.0, np.nextafter(period, 0.0), out=ts)
    macro = macro_of_spad[spad]
    order = np.lexsort((ts, cyc, macro))
    macro, spad, cyc, ts, width = macro[order], spad[order], cyc[order], ts[order], width[order]
    t_abs = cyc * period + ts
    is_edge, end = _kernels.spad_output_edges(spad, t_abs, width, n_spad)
    macro = macro[is_edge]
    starts = np.searchsorted(macro, np.arange(n_macro + 1)).astype(np.int64)
    return starts, cyc[is_edge], ts[is_edge], t_abs[is_edge], (end - t_abs)[is_edge]
