"""numba kernels of the tdc package: the preparation, the per-event loops of the four
architectures, and the per-row loop of the depth extraction.

Every architecture kernel takes only arrays and scalars and walks the SPAD-output
rising edges of one macro-pixel after another, ``starts[m]:starts[m + 1]``, in
time order, adding its counts to a caller's (n_macro, n_bins) array. Times come
as the integer cycle ``cyc``, the time within the cycle ``ts`` in [0, period)
and, for comparisons across cycle borders, the absolute time
``t_abs = cyc * period + ts`` [s]. Kernels release the GIL (``nogil``), so a
pipeline can run scan positions on threads. Each kernel has a plain-numpy
reference in ``tests/tdc/test_tdc_kernels.py`` (the depth kernel in
``tests/tdc/test_tdc_depth_kernel.py``) and is also run through its ``py_func``
there (STYLE.md, "Tests and numba"). Fast paths (the SST sample count, the
unsaturated SST sum, the TDC code) give the same integers as the definitions,
which the tests check at ties.
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

from spadbase.jit import KERNEL

__all__ = [
    "coincidence_hist",
    "convert_bin",
    "first_photon_hist",
    "group_edges",
    "multi_event_hist",
    "or_rising_edges",
    "pairwise_sum",
    "peak_rows",
    "samples_before",
    "spad_output_edges",
    "sst_edge_hist",
    "sst_edge_hist_slots",
    "sst_level_hist",
    "sst_level_hist_slots",
    "sst_sample_runs",
    "sst_slot_runs",
]


_U1 = np.uint64(1)  # unsigned index arithmetic (see group_edges)


@njit(**KERNEL)
def spad_output_edges(spad, t_abs, width, n_spad):  # pragma: no cover - numba
    """Rising edges of each SPAD's output and the end of the pulse each edge starts.

    A SPAD's output is the union of its avalanche pulses ``[t, t + width)``; an
    avalanche while the output is still high (only possible when the pulse is
    longer than the dead time) extends the pulse and makes no new edge. Events
    of each SPAD must come in time order.

    Returns ``(is_edge, end)``: bool per event, and for edges the end of the
    merged pulse [s].
    """
    n = t_abs.shape[0]
    is_edge = np.zeros(n, np.bool_)
    end = np.empty(n)
    cur = np.full(n_spad, -1, np.int64)
    for i in range(n):
        s = spad[i]
        t = t_abs[i]
        e = t + width[i]
        j = cur[s]
        end[i] = e
        if j >= 0 and t < end[j]:
            if e > end[j]:
                end[j] = e
        else:
            is_edge[i] = True
            cur[s] = i
    return is_edge, end


@njit(**KERNEL)
def group_edges(
    cycle, spad, ts_in, width, first_cycle, period, macro_of_spad, n_macro, rows
):  # pragma: no cover - numba
    """Events (sorted by cycle, t_s) -> SPAD-output rising edges grouped by macro-pixel.

    The one pass of :func:`tdc._prepare.prepare` for events in contract order:
    ``t_s`` outside ``[0, period)`` moves to the cycle it falls in (clipped
    below ``period``), a stable counting sort groups by macro-pixel (time order
    kept; events are scattered to the macro-pixels in input order, so reads and
    writes stay sequential), and each SPAD's pulses merge as in
    :func:`spad_output_edges`. Returns ``(status, starts, cyc, ts, t_abs, dur)``:
    status 0 = done; 1 = the normalised times are far from (cycle, t_s) order (the
    caller sorts and takes the general path), 2 = a ``spad`` outside the layout;
    for 1 and 2 the arrays are empty. ``rows`` is scratch, an int64 array of
    at least ``(n, 4)`` (the caller's, reused from call to call: ``tdc._prepare``).

    A few events out of order (the jitter of an avalanche near a cycle border
    carries it into the neighbouring cycle, behind or ahead of rows already
    emitted) are put in place inside their macro-pixel by a stable insertion
    sort, which costs one move per inversion; past ``4 n`` moves the input is
    not "nearly sorted" and status 1 hands it to the caller's full sort. The
    stable order equals that of the caller's ``lexsort``, so both paths give
    the same edges.

    Layout (speed, docs/scan.md "Speed"): the scatter writes each event as one
    32-byte row ``(cycle, t_s, width, spad)`` of ``rows`` (int64; the floats
    through a float64 view of the same memory, so exact), one write stream per
    macro-pixel instead of four (the scattered writes to four arrays were ~2/3
    of this kernel); each macro-pixel's rows are then merged straight into
    the compact outputs, its durations taken as soon as its edges are
    complete. ``rows`` comes from the caller because a fresh block per call
    (32 bytes per event beside the 32 of the outputs) made glibc return the
    freed memory to the system after each call and fault it in again on the
    next: 3x slower from ~140 000 events up.
    """
    n = ts_in.shape[0]
    n_spad = macro_of_spad.shape[0]
    below = np.nextafter(period, 0.0)
    near = 0.999999 * period  # below this, floor(t / period) is 0 whatever the rounding
    counts = np.zeros(n_macro, np.int64)
    for i in range(n):  # check and count: the SPADs only (the times are read once, below)
        s = spad[i]
        if s < 0 or s >= n_spad:
            e = np.empty(0, np.int64)
            f = np.empty(0)
            return 2, e, e, f, f, f
        counts[macro_of_spad[s]] += 1
    # unsigned indices in the passes over every event: numba adds a negative-index
    # wrap-around to each access with a signed one (~20 % of this kernel's time)
    seg = np.empty(n_macro + 1, np.uint64)
    pos_u = np.empty(n_macro, np.uint64)
    acc = np.uint64(0)
    for m in range(n_macro):
        seg[m] = acc
        pos_u[m] = acc
        acc += np.uint64(counts[m])
    seg[n_macro] = acc
    # the rows: columns 0 (cycle) and 3 (spad) as int64, 1 (t_s) and 2 (width) as
    # float64 through a view of the same block
    if rows.shape[0] < n or rows.shape[1] != 4:
        raise ValueError("group_edges: rows must be an (>= n, 4) int64 array")
    gi = rows
    gf = rows.view(np.float64)
    ordered = True
    c_prev = np.int64(0)
    t_prev = 0.0
    for i in range(n):  # stable scatter: the (cycle, t_s) order is kept inside each macro-pixel
        s = spad[i]
        c = cycle[i] - first_cycle
        t = ts_in[i]
        if t < 0.0 or t >= near:  # as numpy: shift = floor(t / period), then clip
            sh = np.int64(np.floor(t / period))
            if sh != 0:
                c += sh
                t = min(max(t - sh * period, 0.0), below)
        if i > 0 and (c < c_prev or (c == c_prev and t < t_prev)):
            ordered = False
        c_prev = c
        t_prev = t
        mu = np.uint64(macro_of_spad[np.uint64(s)])  # s >= 0: checked in the first pass
        j = pos_u[mu]
        pos_u[mu] = j + _U1
        gi[j, 0] = c
        gf[j, 1] = t
        gf[j, 2] = width[i]
        gi[j, 3] = s
    # the outputs: the float arrays live in one block, as views at staggered offsets
    # (separate arrays of one size, same addresses modulo 4 KiB, were ~1.6x slower)
    fblk = np.empty(3 * n + 48)
    o_ts = fblk[0:n]
    o_end = fblk[n + 24 : 2 * n + 24]  # each edge's end, then its duration
    t_abs = fblk[2 * n + 48 : 3 * n + 48]
    o_cyc = np.empty(n, np.int64)
    cur = np.full(n_spad, -1, np.int64)
    starts = np.zeros(n_macro + 1, np.int64)
    budget = 4 * n + 64
    moves = 0
    k = np.uint64(0)
    for m in range(n_macro):
        a = seg[m]
        b = seg[m + 1]
        if not ordered:  # stable insertion sort of the rows, bounded (docstring)
            for i in range(a + _U1, b):
                c = gi[i, 0]
                t = gf[i, 1]
                jj = np.int64(i) - 1
                if gi[jj, 0] < c or (gi[jj, 0] == c and gf[jj, 1] <= t):
                    continue
                w = gf[i, 2]
                sp = gi[i, 3]
                while jj >= np.int64(a) and (gi[jj, 0] > c or (gi[jj, 0] == c and gf[jj, 1] > t)):
                    gi[jj + 1, 0] = gi[jj, 0]
                    gf[jj + 1, 1] = gf[jj, 1]
                    gf[jj + 1, 2] = gf[jj, 2]
                    gi[jj + 1, 3] = gi[jj, 3]
                    jj -= 1
                    moves += 1
                gi[jj + 1, 0] = c
                gf[jj + 1, 1] = t
                gf[jj + 1, 2] = w
                gi[jj + 1, 3] = sp
                if moves > budget:
                    e = np.empty(0, np.int64)
                    f = np.empty(0)
                    return 1, e, e, f, f, f
        # merge each SPAD's pulses into the compact outputs
        k0 = k
        for j in range(a, b):
            su = np.uint64(gi[j, 3])
            c = gi[j, 0]
            t = gf[j, 1]
            ta = c * period + t
            e = ta + gf[j, 2]
            q = cur[su]
            if q >= 0 and ta < o_end[np.uint64(q)]:  # o_end[q]: the end of the edge at q
                if e > o_end[np.uint64(q)]:
                    o_end[np.uint64(q)] = e
            else:
                o_cyc[k] = c
                o_ts[k] = t
                t_abs[k] = ta
                o_end[k] = e
                cur[su] = np.int64(k)
                k += _U1
        for q in range(k0, k):  # a SPAD lies in one macro-pixel: these edges are complete
            o_end[q] = o_end[q] - t_abs[q]
        starts[m + 1] = np.int64(k)
    nk = np.int64(k)
    return 0, starts, o_cyc[:nk], o_ts[:nk], t_abs[:nk], o_end[:nk]


@njit(**KERNEL)
def or_rising_edges(starts, t_abs, or_width, high_until):  # pragma: no cover - numba
    """Which edges make a rising edge at the output of an OR tree.

    Each input edge drives a pulse ``[t, t + or_width)`` into the OR of its
    macro-pixel; an edge arriving while the OR output is high merges into it.
    ``or_width = 0`` passes every edge. ``high_until`` (n_macro,) is the time
    each OR output stays high from earlier edges (``-inf``: low), updated in
    place so that a stream of chunks continues where the last one ended.
    """
    out = np.zeros(t_abs.shape[0], np.bool_)
    for m in range(starts.shape[0] - 1):
        hu = high_until[m]
        for i in range(np.uint64(starts[m]), np.uint64(starts[m + 1])):  # unsigned: no wrap
            t = t_abs[i]
            if t >= hu:
                out[i] = True
                hu = t + or_width
            elif t + or_width > hu:
                hu = t + or_width
        high_until[m] = hu
    return out


_TIE_BINS = 1e-5  # |y - k| margin [DNL periods] of _periods' product path (its docstring)
_BIG_BINS = 2.0**31  # |y| below this: the product is within 7.3e-7 of the quotient


@njit(**KERNEL, inline="always")
def _inverse(plen):  # pragma: no cover - numba
    """``1 / plen`` for :func:`_periods`, NaN (its exact path always) outside [1e-300, 1e300]
    (a subnormal inverse, or one that overflows, would break the product's error bound)."""
    if plen >= 1e-300 and plen <= 1e300:
        return 1.0 / plen
    return np.nan


@njit(**KERNEL, inline="always")
def _periods(ts, plen, inv_plen):  # pragma: no cover - numba
    """``floor(ts / plen)`` (the quotient correctly rounded, then floored), from a product.

    ``y = ts * inv_plen`` with ``inv_plen`` = ``1 / plen`` rounded lies within
    ``3.4e-16 |y|`` of the exact quotient, and so does ``ts / plen`` rounded: for
    ``|y| < 2^31`` the two are within 7.3e-7 of each other. Where ``y`` is at least
    ``_TIE_BINS`` (1e-5) from an integer both have the same floor, ``floor(y)``;
    nearer a tie, or for a large, infinite or NaN ``y``, the quotient is taken
    itself. So the result is that of ``np.floor(ts / plen)`` bit for bit, while a
    division (~13 cycles of latency, in the converters' loops where ``plen`` cannot be
    hoisted out of them) is left for about one time in 50 000.
    """
    y = ts * inv_plen
    k = np.floor(y)
    f = y - k
    if abs(y) < _BIG_BINS and f >= _TIE_BINS and f <= 1.0 - _TIE_BINS:
        return k
    return np.floor(ts / plen)


@njit(**KERNEL, inline="always")
def _code(ts, edges, plen, inv_plen):  # pragma: no cover - numba
    """:func:`convert_bin` with ``plen = edges[-1]`` and ``inv_plen = _inverse(plen)``
    taken once by the caller, outside its loop."""
    p = edges.shape[0] - 1
    q = _periods(ts, plen, inv_plen)
    if p == 1:
        return np.int64(q)
    r = ts - q * plen
    j = np.int64(r * p / plen) if r > 0.0 else np.int64(0)
    j = min(j, p - 1)
    while j > 0 and edges[j] > r:
        j -= 1
    while j < p - 1 and edges[j + 1] <= r:
        j += 1
    return np.int64(q) * p + j


@njit(**KERNEL)
def convert_bin(ts, edges):  # pragma: no cover - numba
    """TDC code of a time within the cycle, for bin edges repeating with period ``edges[-1]``.

    ``edges`` (P + 1,) are the bin edges of one DNL period, ``edges[0] = 0`` and
    ``edges[P] = P * bin_s``; the ideal converter is ``edges = [0, bin_s]``.
    The code is ``q P + j`` with ``q = floor(ts / edges[P])`` and ``j`` the last
    edge at or before the rest (``searchsorted(edges, r, "right") - 1``, clamped
    to ``[0, P - 1]``), found from the estimate ``r P / edges[P]`` and a few exact
    comparisons (none for the ideal converter). ``q`` comes from a product
    (:func:`_periods`, the same integer as the quotient's); the converters call
    :func:`_code` with the inverse taken once.
    """
    p = edges.shape[0] - 1
    plen = edges[p]
    return _code(ts, edges, plen, _inverse(plen))


@njit(**KERNEL)
def first_photon_hist(
    starts, cyc, ts, mask, window, n_cycles, edges, n_bins, counts
):  # pragma: no cover - numba
    """First OR rising edge of each cycle inside [0, window) -> one count at most per cycle.

    Counts are added to ``counts`` (n_macro, n_bins) in place (and it is returned),
    so a stream accumulates without a new array per chunk.
    """
    plen = edges[edges.shape[0] - 1]
    inv_plen = _inverse(plen)  # once: the loop's codes are products
    n_macro = starts.shape[0] - 1
    for m in range(n_macro):
        last = -1
        row = counts[m]
        for i in range(np.uint64(starts[m]), np.uint64(starts[m + 1])):  # unsigned: no wrap
            if not mask[i]:
                continue
            c = cyc[i]
            if c < 0 or c >= n_cycles or c == last:
                continue
            last = c  # the first OR edge of the cycle; later ones are ignored
            if ts[i] < window:
                k = _code(ts[i], edges, plen, inv_plen)
                if k < n_bins:
                    row[np.uint64(k)] += 1  # k >= 0: ts >= 0
    return counts


@njit(**KERNEL)
def coincidence_hist(
    starts, cyc, ts, t_abs, k, tau, conversions, window, n_cycles, edges, n_bins, prev, counts
):  # pragma: no cover - numba
    """k-fold coincidence detector: an event at each up-crossing of (open windows >= k).

    Every SPAD edge opens a window ``[t, t + tau)``; the comparator output is high
    while at least ``k`` windows are open, and its rising edge (the k-th edge of a
    coincidence) is converted if it falls in [0, window), up to ``conversions``
    per cycle. ``prev`` (n_macro, k) holds the times of the last ``k`` edges
    before this chunk (ascending, ``-inf`` padded); it is updated in place.
    Counts are added to ``counts`` (n_macro, n_bins) in place (and it is returned).
    """
    plen = edges[edges.shape[0] - 1]
    inv_plen = _inverse(plen)  # once: the loop's codes are products
    n_macro = starts.shape[0] - 1
    for m in range(n_macro):
        # unsigned indices in the loop over the edges (no negative-index wrap-around)
        first = np.uint64(starts[m])
        lo = first
        row = counts[m]
        last_c = -1
        n_conv = 0
        for i in range(first, np.uint64(starts[m + 1])):
            early = t_abs[i] - tau
            while t_abs[lo] <= early:
                lo += _U1
            n_open = np.int64(i) - np.int64(lo) + 1
            if lo == first:  # windows of the previous chunk's edges may still be open
                for j in range(k):
                    if prev[m, j] > early:
                        n_open += 1
            if n_open != k:  # below threshold, or the comparator was already high
                continue
            c = cyc[i]
            if c < 0 or c >= n_cycles or ts[i] >= window:
                continue
            if c != last_c:
                last_c = c
                n_conv = 0
            if n_conv >= conversions:
                continue
            n_conv += 1
            b = _code(ts[i], edges, plen, inv_plen)
            if b < n_bins:
                row[np.uint64(b)] += 1  # b >= 0: ts >= 0
        # keep the last k edge times for the next chunk
        n_new = starts[m + 1] - starts[m]
        keep = np.empty(k)
        for j in range(k):
            src = n_new - k + j  # index into this chunk's edges; < 0 reaches into prev
            keep[j] = t_abs[starts[m] + src] if src >= 0 else prev[m, k + src]
        for j in range(k):  # not prev[m, :] = keep: numba's slice assignment compiles its
            prev[m, j] = keep[j]  # shape-mismatch message (str of tuples), ~3.6 CPU-s cold
    return counts


@njit(**KERNEL)
def multi_event_hist(
    starts, cyc, ts, t_abs, mask, dead_time, window, n_cycles, edges, n_bins, free_at_in, counts
):  # pragma: no cover - numba
    """Every OR rising edge in [0, window) converted, unless inside the converter dead time.

    ``free_at_in`` (n_macro,) is when each converter is free again (updated in place).
    Counts are added to ``counts`` (n_macro, n_bins) in place (and it is returned).
    """
    plen = edges[edges.shape[0] - 1]
    inv_plen = _inverse(plen)  # once: the loop's codes are products
    n_macro = starts.shape[0] - 1
    for m in range(n_macro):
        free_at = free_at_in[m]
        row = counts[m]
        for i in range(np.uint64(starts[m]), np.uint64(starts[m + 1])):  # unsigned: no wrap
            if not mask[i]:
                continue
            c = cyc[i]
            if c < 0 or c >= n_cycles or ts[i] >= window or t_abs[i] < free_at:
                continue
            b = _code(ts[i], edges, plen, inv_plen)
            if b < n_bins:
                row[np.uint64(b)] += 1  # b >= 0: ts >= 0
            free_at = t_abs[i] + dead_time
        free_at_in[m] = free_at
    return counts


@njit(**KERNEL, inline="always")
def _below(a, v):  # pragma: no cover - numba
    """Entries of the sorted ``a`` strictly below ``v``: ``np.searchsorted(a, v, "left")``
    for finite ``v``, a bisection written out (numba's searchsorted and its NaN-ordered
    comparisons were ~0.45 CPU-s of a first run's compilation, issue 15)."""
    lo = 0
    hi = a.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**KERNEL)
def samples_before(ts, offsets, plen, n_bins):  # pragma: no cover - numba
    """Number of SST samples of one cycle strictly before ``ts``, at most ``n_bins``.

    Sample ``k`` sits at ``(k // P) * plen + offsets[k % P]``, with ``offsets``
    (P,) increasing inside [0, plen).
    """
    p = offsets.shape[0]
    q = np.floor(ts / plen)
    r = ts - q * plen
    k = np.int64(q) * p + _below(offsets, r)
    if k < 0:
        return np.int64(0)
    if k > n_bins:
        return np.int64(n_bins)
    return k


_EPS_BIN = 1e-6
"""Margin, in bins, of the fast sample count: closer than this to a sample instant or a bin
edge, :func:`sst_sample_runs` asks :func:`samples_before` (rounding errors are ~1e-12 bin)."""


@njit(**KERNEL, inline="always")
def _pulse_ends(t, dur, period, inv_b):  # pragma: no cover - numba
    """Pulse ``[t, t + dur)`` in bins: ``(t / b, te / b, te, wrapped)``, its end ``te``
    taken into its own cycle (``wrapped``: it ends in the next one). Shared by
    :func:`_runs_uniform` and :func:`_runs_phased`, inlined so both loops stay as fast."""
    te = t + dur
    sh = te >= period
    te = te - period if sh else te
    return t * inv_b, te * inv_b, te, sh


@njit(**KERNEL, inline="always")
def _tie_margin(f0, d0, f1, d1):  # pragma: no cover - numba
    """How close (in bins) start or end come to a bin edge (``f``) or their sample (``d``)."""
    return min(min(min(f0, 1.0 - f0), abs(d0)), min(min(f1, 1.0 - f1), abs(d1)))


@njit(**KERNEL)
def _runs_uniform(ts, dur, period, thr, inv_b, n_bins, k0, k1, bad):  # pragma: no cover - numba
    """Fast sample counts when every phase sits at the same fraction ``thr`` of its bin.

    Branch-free (vectorised): the sample of bin ``a = floor(t / b)`` is before ``t``
    when ``t / b - a > thr``. Flags ``bad`` where that test or ``a`` is within
    ``_EPS_BIN`` of a tie, or the pulse ends beyond the next cycle.
    """
    nb = np.float64(n_bins)
    per_lo = period - _EPS_BIN / inv_b
    n_bad = 0
    for i in range(np.uint64(ts.shape[0])):  # unsigned: no wrap-around checks
        y0, y1, te, sh = _pulse_ends(ts[i], dur[i], period, inv_b)
        a0 = np.floor(y0)
        f0 = y0 - a0
        d0 = f0 - thr
        a1 = np.floor(y1)
        f1 = y1 - a1
        d1 = f1 - thr
        u = _tie_margin(f0, d0, f1, d1)
        b = (u < _EPS_BIN) | (y0 < 0.0) | (te >= per_lo)
        k0[i] = np.int32(min(a0 + (1.0 if d0 > 0.0 else 0.0), nb))
        k1[i] = np.int32(min(a1 + (1.0 if d1 > 0.0 else 0.0), nb) + (nb if sh else 0.0))
        bad[i] = b
        n_bad += b
    return n_bad


@njit(**KERNEL)
def _runs_phased(ts, dur, period, thr, inv_b, n_bins, k0, k1, bad):  # pragma: no cover - numba
    """:func:`_runs_uniform` with one fraction ``thr[p]`` per clock phase (skew)."""
    p = thr.shape[0]
    nb = np.int64(n_bins)
    per_lo = period - _EPS_BIN / inv_b
    n_bad = 0
    for i in range(np.uint64(ts.shape[0])):  # unsigned: no wrap-around checks
        y0, y1, te, sh = _pulse_ends(ts[i], dur[i], period, inv_b)
        if y0 < 0.0 or te >= per_lo:
            bad[i] = True
            n_bad += 1
            continue
        a0 = np.int64(y0)
        a1 = np.int64(y1)
        f0 = y0 - a0
        f1 = y1 - a1
        d0 = f0 - thr[np.uint64(a0 % p)]
        d1 = f1 - thr[np.uint64(a1 % p)]
        u = _tie_margin(f0, d0, f1, d1)
        b = u < _EPS_BIN
        k0[i] = min(a0 + np.int64(d0 > 0.0), nb)
        k1[i] = min(a1 + np.int64(d1 > 0.0), nb) + (nb if sh else 0)
        bad[i] = b
        n_bad += b
    return n_bad


def sst_sample_runs(ts, dur, period, offsets, plen, n_bins, *, _py=False):
    """The samples each SPAD pulse covers, relative to its own cycle.

    A pulse ``[ts, ts + dur)`` of cycle ``c`` covers the global samples
    ``[c n + k0, c n + k1)`` (``n = n_bins``): ``k0 = samples_before(ts)`` and
    ``k1 = s n + samples_before(ts + dur - s T)``, ``s = floor((ts + dur) / T)``.
    Returns ``(k0, k1)`` as int32, exactly these integers: a count from
    ``t / b`` (one multiplication) wherever ``t`` is further than ``_EPS_BIN``
    bins from a sample instant and a bin edge, :func:`samples_before` elsewhere
    (and for the rare pulse that ends past the next cycle). ``offsets`` must lie
    in their own bins, ``p b <= o_p <= (p + 1) b`` (skew within +-b/2).

    The choice of count (every phase at one fraction of its bin, one fraction per
    phase, or none inside its bin) is made here, in Python, so that numba compiles
    only the count a configuration uses (issue 15: the first run compiles nothing
    it does not run). ``_py``: the kernels' interpreted ``py_func`` (the tests'
    second path).
    """
    n = ts.shape[0]
    if n_bins > 2**29:
        raise ValueError("sst_sample_runs: too many bins for int32 sample indices")
    p = offsets.shape[0]
    inv_b = p / plen
    # where each phase samples inside its bin, as a fraction of the bin
    thr = offsets * inv_b - np.arange(p)
    uniform = bool(np.all(np.abs(thr - thr[0]) < 1e-12))  # no skew: 1/2 up to rounding
    inside = bool(np.all((-1e-12 <= thr) & (thr <= 1.0 + 1e-12)))
    k0 = np.empty(n, np.int32)
    k1 = np.empty(n, np.int32)
    bad = np.empty(n, np.bool_)
    if not inside:  # a sample outside its own bin: no fast count
        bad[:] = True
        n_bad = n
    elif uniform:
        runs = _runs_uniform.py_func if _py else _runs_uniform
        n_bad = runs(ts, dur, period, thr[0], inv_b, n_bins, k0, k1, bad)
    else:
        runs = _runs_phased.py_func if _py else _runs_phased
        n_bad = runs(ts, dur, period, thr, inv_b, n_bins, k0, k1, bad)
    if n_bad:
        fix = _runs_exact.py_func if _py else _runs_exact
        fix(ts, dur, period, offsets, plen, n_bins, bad, k0, k1)
    return k0, k1


sst_sample_runs.py_func = functools.partial(sst_sample_runs, _py=True)  # type: ignore[attr-defined]


@njit(**KERNEL)
def _runs_exact(ts, dur, period, offsets, plen, n_bins, bad, k0, k1):  # pragma: no cover - numba
    """:func:`samples_before` for the pulses flagged ``bad`` (the slow count, exact at ties)."""
    for i in range(ts.shape[0]):
        if bad[i]:
            te = ts[i] + dur[i]
            shift = np.int64(np.floor(te / period))
            te = te - shift * period
            e = shift * n_bins + samples_before(te, offsets, plen, n_bins)
            if e > 2**31 - 1:
                raise ValueError("sst_sample_runs: pulse longer than 2**31 samples")
            k0[i] = samples_before(ts[i], offsets, plen, n_bins)
            k1[i] = e


@njit(**KERNEL)
def _add_range(diff, g0, g1, v, n_bins, n_cycles):  # pragma: no cover - numba
    """Add ``v`` to global samples [g0, g1) of ``diff`` (n_bins + 1,), folded onto each cycle."""
    if g0 < 0:
        g0 = 0
    g_max = n_cycles * n_bins
    if g1 > g_max:
        g1 = g_max
    if g1 <= g0:
        return
    c = g0 // n_bins
    while c * n_bins < g1:
        lo = max(g0, c * n_bins) - c * n_bins
        hi = min(g1, (c + 1) * n_bins) - c * n_bins
        diff[lo] += v
        diff[hi] -= v
        c += 1


@njit(**KERNEL, inline="always")
def _global_run(cyc, k0, k1, n_bins):  # pragma: no cover - numba
    """A pulse's cycle start and samples ``[g0, g1)`` in the chunk's global sample index."""
    base = cyc * n_bins
    return base, base + k0, base + k1


@njit(**KERNEL, inline="always")
def _earliest(active, n_act):  # pragma: no cover - numba
    """Index of the open run that ends first among ``active[:n_act]`` (a few SPADs: a scan)."""
    j_min = 0
    for j in range(1, n_act):
        if active[j] < active[j_min]:
            j_min = j
    return j_min


@njit(**KERNEL)
def _level_unsaturated(
    lo, hi, cyc, k0, k1, n_cycles, n_bins, lim, carry_m, diff, ring, carry_out
):  # pragma: no cover - numba
    """Runs of edges ``lo:hi`` (and the carried runs) into ``diff``, without saturation.

    Valid only while no more than ``lim`` runs overlap. That is checked on the
    fly with a bound that needs no sweep: with runs sorted by start ``g0`` and at
    most ``D`` samples long (``D`` the longest so far), a run that started at or
    before ``g0[i - lim]`` has ended by ``g0[i]`` when ``g0[i] - g0[i - lim] >= D``,
    so at most ``lim`` runs cover the start of run ``i`` (and the level is highest
    at some run start). Returns ``(ok, n_out)``: False as soon as the bound
    fails (the caller then sweeps exactly); ``carry_out[:n_out]`` are the ends
    of runs that go on past the chunk, in the next chunk's index.
    """
    mask = ring.shape[0] - 1
    g_max = n_cycles * n_bins
    d_max = np.int64(0)
    cnt = 0
    n_out = 0
    for j in range(carry_m.shape[0]):  # carried runs start at g = 0
        e = carry_m[j]
        if e > 0:
            _add_range(diff, np.int64(0), e, np.int64(1), n_bins, n_cycles)
            d_max = max(d_max, e)
            ring[cnt & mask] = 0
            cnt += 1
            if e > g_max:
                carry_out[n_out] = e - g_max
                n_out += 1
    if cnt > lim:
        return False, n_out
    for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wrap-around checks
        base, g0, g1 = _global_run(cyc[i], k0[i], k1[i], n_bins)
        if g1 <= g0:
            continue  # the pulse falls between two samples
        if g1 - base <= n_bins and base >= 0 and base < g_max:
            # the common case: inside one cycle of this chunk (g - base = k0, k1 >= 0)
            diff[np.uint64(g0 - base)] += 1
            diff[np.uint64(g1 - base)] -= 1
        else:
            _add_range(diff, g0, g1, np.int64(1), n_bins, n_cycles)
            if g1 > g_max:
                if n_out >= carry_out.shape[0]:
                    return False, n_out
                carry_out[n_out] = g1 - g_max
                n_out += 1
        d_max = max(d_max, g1 - g0)
        if cnt >= lim and g0 - ring[np.uint64((cnt - lim) & mask)] < d_max:
            return False, n_out
        ring[np.uint64(cnt & mask)] = g0
        cnt += 1
    return True, n_out


@njit(**KERNEL)
def _level_swept(
    lo, hi, cyc, k0, k1, n_cycles, n_bins, max_level, carry_m, diff, active
):  # pragma: no cover - numba
    """Runs of edges ``lo:hi`` into ``diff`` with saturation: the sweep over run ends.

    Where ``n > max_level`` runs are open, ``-(n - max_level)`` is added over
    that stretch. ``carry_m`` is updated in place (see :func:`sst_level_hist`).
    """
    cap = carry_m.shape[0]
    g_max = n_cycles * n_bins
    n_act = 0
    last = np.int64(0)
    for j in range(cap):  # runs carried over from the previous chunk start at g = 0
        if carry_m[j] > 0:
            _add_range(diff, np.int64(0), carry_m[j], np.int64(1), n_bins, n_cycles)
            active[n_act] = carry_m[j]
            n_act += 1
    for i in range(lo, hi):
        base, g0, g1 = _global_run(cyc[i], k0[i], k1[i], n_bins)
        if g1 <= g0:
            continue  # the pulse falls between two samples
        _add_range(diff, g0, g1, np.int64(1), n_bins, n_cycles)
        # close the runs that ended at or before g0 (earliest first)
        while n_act > 0:
            j_min = _earliest(active, n_act)
            e = active[j_min]
            if e > g0:
                break
            if n_act > max_level:
                _add_range(diff, last, e, max_level - n_act, n_bins, n_cycles)
            last = e
            n_act -= 1
            active[j_min] = active[n_act]
        if n_act > max_level:
            _add_range(diff, last, g0, max_level - n_act, n_bins, n_cycles)
        last = g0
        if n_act >= cap:
            raise RuntimeError("sst_level_hist: more overlapping pulses than SPADs")
        active[n_act] = g1
        n_act += 1
    n_carry = 0
    for j in range(cap):
        carry_m[j] = 0
    for j in range(n_act):  # runs that go on into the next chunk
        if active[j] > g_max:
            carry_m[n_carry] = active[j] - g_max
            n_carry += 1
    while n_act > 0:  # drain (corrections past g_max are dropped here, redone next chunk)
        j_min = _earliest(active, n_act)
        e = active[j_min]
        if n_act > max_level:
            _add_range(diff, last, e, max_level - n_act, n_bins, n_cycles)
        last = e
        n_act -= 1
        active[j_min] = active[n_act]


def sst_level_hist(
    starts,
    cyc,
    ts,
    dur,
    period,
    n_cycles,
    offsets,
    plen,
    n_bins,
    max_level,
    carry,
    counts,
    *,
    _py=False,
):
    """SST level histogram: per sample, the number of SPADs high, saturated, summed over cycles.

    Each SPAD pulse ``[t, t + dur)`` covers a run of consecutive samples in the
    global sample index ``g = cycle * n_bins + k`` (cycles are back to back in
    it, the unsampled rest of a cycle after the window is skipped;
    :func:`sst_sample_runs`). The runs go into a difference array (one +1 and
    one -1 per cycle a run touches), cumulated once per macro-pixel, so the
    cost is per pulse, not per sample. Saturation at ``max_level`` is a sweep
    over the run ends of the simultaneously high SPADs (at most
    ``carry.shape[1]``): where ``n > max_level`` are high, ``-(n - max_level)``
    is added over that stretch. A macro-pixel whose runs provably never
    overlap more than ``max_level`` deep skips the sweep
    (:func:`_level_unsaturated`); the result is the same integers.

    ``carry`` (n_macro, cap) holds the ends (in this chunk's ``g``) of runs that
    started in the previous chunk, 0 = none; on return, the ends of runs that
    go on past this chunk, in the next chunk's ``g``. The levels are added to
    ``counts`` (n_macro, n_bins) in place (and it is returned).

    The sweep is compiled and run only for the macro-pixels that need it
    (:func:`_level_rows`): 37 passes of macro-pixels in the default frame (issue 15).
    """
    k0, k1 = sst_sample_runs(ts, dur, period, offsets, plen, n_bins, _py=_py)
    return _level_rows(
        starts, cyc, k0, k1, n_cycles, n_bins, max_level, carry, counts, _NO_BINS, _py=_py
    )


sst_level_hist.py_func = functools.partial(sst_level_hist, _py=True)  # type: ignore[attr-defined]


_NO_BINS = np.empty(0, np.int64)
"""``slot_bin`` of :func:`_level_rows` when slot ``k`` is bin ``k`` (samples in order)."""


def _level_rows(
    starts, cyc, k0, k1, n_cycles, n_bins, max_level, carry, counts, slot_bin, *, _py=False
):
    """The levels of the runs ``[k0, k1)`` added to ``counts`` (``n_bins`` slots a cycle).

    Slot ``j`` of a cycle is bin ``slot_bin[j]`` (bin ``j`` when ``slot_bin`` is empty;
    dropped when -1). Shared by :func:`sst_level_hist` and :func:`sst_level_hist_slots`.
    Every macro-pixel first takes the unsaturated sum (:func:`_level_rows_unsaturated`);
    those whose bound fails are swept (:func:`_level_rows_swept`), a kernel numba then
    compiles only when some macro-pixel needs it. Each macro-pixel's row and carry are
    its own, so the result is the one pass's, integer for integer.
    """
    failed = np.empty(starts.shape[0] - 1, np.int64)
    fast = _level_rows_unsaturated.py_func if _py else _level_rows_unsaturated
    n_failed = fast(
        starts, cyc, k0, k1, n_cycles, n_bins, max_level, carry, counts, slot_bin, failed
    )
    if n_failed:
        swept = _level_rows_swept.py_func if _py else _level_rows_swept
        swept(
            failed[:n_failed], starts, cyc, k0, k1, n_cycles, n_bins, max_level, carry, counts,
            slot_bin,
        )  # fmt: skip
    return counts


@njit(**KERNEL)
def _add_levels(diff, row, n_bins, slot_bin):  # pragma: no cover - numba
    """Cumulate a macro-pixel's difference array into its ``row`` (clearing ``diff``)."""
    acc = np.int64(0)
    if slot_bin.shape[0] == 0:
        for k in range(np.uint64(n_bins)):  # unsigned: no wrap-around checks
            acc += diff[k]
            diff[k] = 0
            row[k] += acc
    else:
        for k in range(n_bins):
            acc += diff[k]
            diff[k] = 0
            b = slot_bin[k]
            if b >= 0:
                row[b] += acc
    diff[n_bins] = 0


@njit(**KERNEL)
def _level_rows_unsaturated(
    starts, cyc, k0, k1, n_cycles, n_bins, max_level, carry, counts, slot_bin, failed
):  # pragma: no cover - numba
    """:func:`_level_unsaturated` on every macro-pixel; those it cannot prove unsaturated
    are left untouched (row and carry) and listed in ``failed``. Returns their number."""
    n_macro = starts.shape[0] - 1
    cap = carry.shape[1]
    lim = min(max_level, cap)  # more than cap open runs is an error the sweep reports
    size = 1
    while size < lim + 1:
        size *= 2
    ring = np.empty(size, np.int64)
    carry_out = np.empty(cap, np.int64)
    diff = np.zeros(n_bins + 1, np.int64)
    n_failed = 0
    for m in range(n_macro):
        lo, hi = starts[m], starts[m + 1]
        ok, n_out = _level_unsaturated(
            lo, hi, cyc, k0, k1, n_cycles, n_bins, lim, carry[m], diff, ring, carry_out
        )
        if ok:
            for j in range(cap):
                carry[m, j] = carry_out[j] if j < n_out else 0
            _add_levels(diff, counts[m], n_bins, slot_bin)
        else:
            diff[:] = 0
            failed[n_failed] = m
            n_failed += 1
    return n_failed


@njit(**KERNEL)
def _level_rows_swept(
    ms, starts, cyc, k0, k1, n_cycles, n_bins, max_level, carry, counts, slot_bin
):  # pragma: no cover - numba
    """:func:`_level_swept` on the macro-pixels ``ms``, into their rows and carries."""
    active = np.empty(carry.shape[1], np.int64)
    diff = np.zeros(n_bins + 1, np.int64)
    for m in ms:
        _level_swept(
            starts[m], starts[m + 1], cyc, k0, k1, n_cycles, n_bins, max_level, carry[m], diff,
            active,
        )  # fmt: skip
        _add_levels(diff, counts[m], n_bins, slot_bin)


@njit(**KERNEL)
def sst_slot_runs(ts, dur, period, slots):  # pragma: no cover - numba
    """The slots each SPAD pulse covers: :func:`sst_sample_runs` on sample instants in any order.

    ``slots`` (n,) are a period's sample instants sorted, in [0, period)
    (``tdc._timing.sample_slots``). A pulse ``[ts, ts + dur)`` of cycle ``c`` covers the
    global slots ``[c n + k0, c n + k1)``: ``k0`` the slots before ``ts``, ``k1 = s n +``
    the slots before ``ts + dur - s T``, ``s = floor((ts + dur) / T)`` (a ``searchsorted``
    each, side ``left``: a slot at the pulse's start is covered, one at its end is not).
    """
    n = ts.shape[0]
    n_s = slots.shape[0]
    k0 = np.empty(n, np.int64)
    k1 = np.empty(n, np.int64)
    for i in range(n):
        te = ts[i] + dur[i]
        shift = np.int64(np.floor(te / period))
        k0[i] = _below(slots, ts[i])
        k1[i] = shift * n_s + _below(slots, te - shift * period)
    return k0, k1


def sst_level_hist_slots(
    starts, cyc, ts, dur, period, n_cycles, slots, slot_bin, max_level, carry, counts, *, _py=False
):
    """:func:`sst_level_hist` with the samples in any order (skews beyond half a bin).

    The runs are counted on the period's sorted instants ``slots`` (:func:`sst_slot_runs`),
    summed and saturated there exactly as :func:`sst_level_hist` does on the bins (the
    saturation is per instant: the order of the instants does not matter to it), and
    the level of slot ``j`` is added to bin ``slot_bin[j]``. ``carry`` holds run ends in
    slots.
    """
    k0, k1 = (sst_slot_runs.py_func if _py else sst_slot_runs)(ts, dur, period, slots)
    return _level_rows(
        starts, cyc, k0, k1, n_cycles, slots.shape[0], max_level, carry, counts, slot_bin, _py=_py
    )


sst_level_hist_slots.py_func = functools.partial(sst_level_hist_slots, _py=True)  # type: ignore[attr-defined]


@njit(**KERNEL, inline="always")
def _edge_run(g, g_max, prev, run, n_carry):  # pragma: no cover - numba
    """One edge of an SST edge-mode count at global sample ``g`` (cycle x samples + slot).

    Returns ``(stored, prev, run, n_carry)``: an edge before the chunk (``g < 0``) is
    dropped; one at or past the chunk's end is not stored, and one exactly at its end
    (``g == g_max``, the next chunk's first sample) is carried; otherwise ``run`` counts
    the edges at the same sample as the previous one (a run longer than the level's
    bits saturates, the caller's test).
    """
    if g < 0:
        return False, prev, run, n_carry
    if g >= g_max:
        return False, prev, run, n_carry + (1 if g == g_max else 0)
    if g == prev:
        return True, prev, run + 1, n_carry
    return True, g, 1, n_carry


@njit(**KERNEL)
def sst_edge_hist_slots(
    starts, cyc, ts, n_cycles, slots, slot_bin, max_level, carry, counts
):  # pragma: no cover - numba
    """:func:`sst_edge_hist` with the samples in any order: an edge is registered at the
    first of the period's sorted instants ``slots`` at or after it (the next period's
    first when none), into bin ``slot_bin`` of that slot; a slot of bin -1 (a sample
    after the window, not stored) loses it. More than ``max_level`` edges on one slot
    saturate; ``carry`` counts the edges registered at this chunk's first slot."""
    n_macro = starts.shape[0] - 1
    n_s = slots.shape[0]
    g_max = n_cycles * n_s
    b0 = slot_bin[0]
    for m in range(n_macro):
        prev = np.int64(-1)
        run = 0
        if carry[m] > 0:
            prev = np.int64(0)
            run = carry[m]
            if b0 >= 0:
                counts[m, b0] += min(run, max_level)
        n_carry = 0
        for i in range(starts[m], starts[m + 1]):
            g = cyc[i] * n_s + _below(slots, ts[i])
            stored, prev, run, n_carry = _edge_run(g, g_max, prev, run, n_carry)
            if stored:
                b = slot_bin[g % n_s]
                if run <= max_level and b >= 0:
                    counts[m, b] += 1
        carry[m] = n_carry
    return counts


@njit(**KERNEL)
def sst_edge_hist(
    starts, cyc, ts, n_cycles, offsets, plen, n_bins, max_level, wrap, carry, counts
):  # pragma: no cover - numba
    """SST edge mode: rising edges registered at the first sample at or after them.

    An edge after the last sample of the window goes to the first sample of the
    next cycle when ``wrap`` (no unstored sample in between), else it is lost.
    More than ``max_level`` edges on one sample saturate. ``carry`` (n_macro,)
    counts edges already registered at this chunk's first sample (wrapped from
    the previous chunk's last cycle); on return, those for the next chunk. Counts
    are added to ``counts`` (n_macro, n_bins) in place (and it is returned).
    """
    n_macro = starts.shape[0] - 1
    g_max = n_cycles * n_bins
    for m in range(n_macro):
        prev = np.int64(-1)
        run = 0
        if carry[m] > 0:
            prev = np.int64(0)
            run = carry[m]
            counts[m, 0] += min(run, max_level)
        n_carry = 0
        for i in range(starts[m], starts[m + 1]):
            k = samples_before(ts[i], offsets, plen, n_bins)
            if k >= n_bins and not wrap:
                continue
            g = cyc[i] * n_bins + k
            stored, prev, run, n_carry = _edge_run(g, g_max, prev, run, n_carry)
            if stored and run <= max_level:
                counts[m, g % n_bins] += 1
        carry[m] = n_carry
    return counts


@njit("float64(float64[::1], int64, int64)", **KERNEL)  # typed: it recurses
def pairwise_sum(a, lo, n):  # pragma: no cover - numba
    """``a[lo:lo + n].sum()`` with numpy's pairwise summation, bit for bit.

    numpy sums a contiguous float64 run in blocks of up to 128 with eight
    accumulators, halving longer runs (``pairwise_sum`` in numpy's loops);
    doing the same here keeps the depth kernel identical to its numpy form.
    """
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
        r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
        i = 8
        m = n - (n % 8)
        while i < m:
            j = lo + i
            r0 += a[j]
            r1 += a[j + 1]
            r2 += a[j + 2]
            r3 += a[j + 3]
            r4 += a[j + 4]
            r5 += a[j + 5]
            r6 += a[j + 6]
            r7 += a[j + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[lo + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return pairwise_sum(a, lo, n2) + pairwise_sum(a, lo + n2, n - n2)


@njit(**KERNEL)
def _window_peak_int(row, n_w):  # pragma: no cover - numba
    """First start of the largest sum of ``n_w`` consecutive integer counts (np.argmax of
    the window sums; integers are exact, so running sums give the same comparisons)."""
    # unsigned indices (no wrap-around checks); 1 <= n_w <= n
    n = row.shape[0]
    w = np.uint64(n_w)
    s = row[0] - row[0]
    for k in range(w):
        s += row[k]
    best = s
    for j in range(_U1, np.uint64(n - n_w + 1)):
        s += row[j + w - _U1] - row[j - _U1]
        best = max(best, s)
    s = row[0] - row[0]
    for k in range(w):
        s += row[k]
    j0 = np.uint64(0)
    while s != best:
        s += row[j0 + w] - row[j0]
        j0 += _U1
    return np.int64(j0)


@njit(**KERNEL)
def _window_peak_float(row, n_w, cs, sums):  # pragma: no cover - numba
    """The same for float counts from sequential prefix sums ``cs`` (as np.cumsum)."""
    # unsigned indices (no wrap-around checks); 1 <= n_w <= n
    n = row.shape[0]
    w = np.uint64(n_w)
    acc = 0.0
    cs[0] = 0.0
    for k in range(np.uint64(n)):
        acc += row[k]
        cs[k + _U1] = acc
    m = np.uint64(n - n_w + 1)
    for j in range(m):
        sums[j] = cs[j + w] - cs[j]
    j0 = 0
    best = sums[0]
    for j in range(_U1, m):
        if sums[j] > best:
            best = sums[j]
            j0 = np.int64(j)
    return j0


@njit(**KERNEL)
def _run_sum(a, lo, hi, acc):  # pragma: no cover - numba
    """``acc + a[lo] + ... + a[hi - 1]``, added in order (0 <= lo)."""
    for k in range(np.uint64(lo), np.uint64(max(hi, lo))):  # unsigned: no wrap-around checks
        acc += a[k]
    return acc


@njit(**KERNEL)
def _run_sum_div(a, lo, hi, acc, div):  # pragma: no cover - numba
    """``acc + a[lo] / div + ... + a[hi - 1] / div``, added in order (0 <= lo)."""
    for k in range(np.uint64(lo), np.uint64(max(hi, lo))):  # unsigned: no wrap-around checks
        acc += np.float64(a[k]) / div
    return acc


@njit(**KERNEL)
def peak_rows(values, cs, eff, eff_div, n_w, b, n_iter):  # pragma: no cover - numba
    """Peak search, flank background and iterated CMM of every macro-pixel row.

    The per-row work of :func:`tdc.depth._find_peak` (its docstring has the
    method), in one pass per row instead of full-length array passes:
    ``values`` (n_macro, n) are the counts the centroid is taken on: int64 counts with
    ``cs`` None, or float64 with ``cs`` a scratch row of ``n + 1`` (their prefix sums). The
    Poisson-equivalent counts are ``eff`` (same shape) or, when ``eff`` is None,
    ``values / eff_div``. Float prefix sums are sequential (as ``np.cumsum``; integer ones
    are exact) and window sums pairwise (as ``ndarray.sum``), so the results equal the
    numpy form bit for bit. ``cs`` and ``eff`` choose their paths by being None or not,
    which numba decides when it compiles (it prunes ``x is None`` branches on arguments),
    so integer counts compile no float path and no per-row ``eff`` (issue 15).

    Returns ``(j0, n_f, bg, net, centroid, w_e, f_e)`` per row: first bin of the
    peak window, flank bins, background per bin, net signal of the final window
    and centroid (NaN where net <= 0) in ``values`` units, and window and flank
    sums of the Poisson-equivalent counts.
    """
    n_macro, n = values.shape
    j0s = np.empty(n_macro, np.int64)
    n_fs = np.empty(n_macro, np.int64)
    bgs = np.empty(n_macro)
    nets = np.empty(n_macro)
    cents = np.empty(n_macro)
    w_es = np.empty(n_macro)
    f_es = np.empty(n_macro)
    sums = np.empty(n - n_w + 1)
    margin = n_w // 2 + 2
    n_loc = n_w + 2 * margin
    net_loc = np.empty(n_loc)
    t_loc = np.empty(n_loc)
    lo_loc = np.empty(n_loc)
    prod = np.empty(n_loc)
    half = 0.5 * n_w * b
    c_max = n * b - half
    for m in range(n_macro):
        row = values[m]
        if cs is None:
            j0 = _window_peak_int(row, n_w)
        else:
            j0 = _window_peak_float(row, n_w, cs, sums)
        lo = max(j0 - n_w, 0)
        hi = min(j0 + 2 * n_w, n)
        n_f = (j0 - lo) + (hi - j0 - n_w)
        # prefix sums at lo <= j0 <= j0 + n_w <= hi: of the counts (c_*) and of the
        # Poisson-equivalent counts (e_*), each accumulated in order as np.cumsum does
        if cs is None:
            c_lo = _run_sum(row, np.int64(0), lo, row[0] - row[0])
            c_j0 = _run_sum(row, lo, j0, c_lo)
            c_jw = _run_sum(row, j0, j0 + n_w, c_j0)
            c_hi = _run_sum(row, j0 + n_w, hi, c_jw)
        else:
            c_lo, c_j0, c_jw, c_hi = cs[lo], cs[j0], cs[j0 + n_w], cs[hi]
        if eff is not None:
            er = eff[m]
            e_lo = _run_sum(er, np.int64(0), lo, 0.0)
            e_j0 = _run_sum(er, lo, j0, e_lo)
            e_jw = _run_sum(er, j0, j0 + n_w, e_j0)
            e_hi = _run_sum(er, j0 + n_w, hi, e_jw)
        elif eff_div != 1.0:
            e_lo = _run_sum_div(row, np.int64(0), lo, 0.0, eff_div)
            e_j0 = _run_sum_div(row, lo, j0, e_lo, eff_div)
            e_jw = _run_sum_div(row, j0, j0 + n_w, e_j0, eff_div)
            e_hi = _run_sum_div(row, j0 + n_w, hi, e_jw, eff_div)
        else:  # values / 1.0 == values
            e_lo, e_j0, e_jw, e_hi = (
                np.float64(c_lo),
                np.float64(c_j0),
                np.float64(c_jw),
                np.float64(c_hi),
            )
        fl = np.float64((c_j0 - c_lo) + (c_hi - c_jw))
        bg = fl / max(n_f, 1) if n_f > 0 else 0.0
        # iterated CMM on the bins near the peak window
        for q in range(n_loc):
            i = j0 - margin + q
            ic = min(max(i, 0), n - 1)
            net_loc[q] = np.float64(row[ic]) - bg if 0 <= i < n else 0.0
            t_loc[q] = (ic + 0.5) * b
            lo_loc[q] = ic * b
        centre = (j0 + 0.5 * n_w) * b
        net = 0.0
        for _ in range(n_iter):
            top = centre + half
            bot = centre - half
            for q in range(n_loc):
                w = min(lo_loc[q] + b, top) - max(lo_loc[q], bot)
                w = min(max(w, 0.0), b)
                prod[q] = w * net_loc[q]
            net = pairwise_sum(prod, 0, n_loc) / b
            for q in range(n_loc):
                prod[q] = prod[q] * t_loc[q]
            moment = pairwise_sum(prod, 0, n_loc) / b
            new = moment / net if net > 0 else centre
            centre = min(max(new, half), c_max)
        j0s[m] = j0
        n_fs[m] = n_f
        bgs[m] = bg
        nets[m] = net
        cents[m] = centre if net > 0 else np.nan
        w_es[m] = e_jw - e_j0
        f_es[m] = (e_j0 - e_lo) + (e_hi - e_jw)
    return j0s, n_fs, bgs, nets, cents, w_es, f_es
