"""Two-path checks of tdc/_kernels.py: numba kernel == its py_func == a plain-numpy reference.

The references are written from the definitions (SPAD high on the union of
its pulses, OR edge = gap to the previous edge >= OR width, SST level =
brute-force count of SPADs high at every sample instant), not from the
kernels' algorithms (difference arrays, sweeps), on small random cases.
"""

from __future__ import annotations

import numpy as np
import pytest

from tdc import _kernels
from tdc._prepare import prepare
from tdc._synthetic import synthetic_events
from tdc._timing import converter_edges, sample_offsets

PERIOD = 20e-9
BIN = 250e-12


def _events(seed: int, n_cycles: int = 40, n_macro: int = 2, width: float | None = None):
    rng = np.random.default_rng(seed)
    return synthetic_events(
        rng=rng,
        n_cycles=n_cycles,
        period_s=PERIOD,
        n_macro=n_macro,
        spads_per_macro=4,
        background_cps=1.5e8,
        signal_photons=3.0,
        signal_t_s=15e-9,
        signal_sigma_s=1e-9,
        dead_time_s=3e-9,
        pulse_width_s=width,
    )


def _both(kernel, *args):
    """Run the compiled kernel and its interpreted py_func on copies of the arguments; the
    results and the state arrays they update in place must agree exactly."""
    a_fast = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    a_slow = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    fast = kernel(*a_fast)
    slow = kernel.py_func(*a_slow)
    for f, s in zip(fast if isinstance(fast, tuple) else (fast,),
                    slow if isinstance(slow, tuple) else (slow,), strict=True):  # fmt: skip
        np.testing.assert_array_equal(f, s)
    for f, s in zip(a_fast, a_slow, strict=True):
        if isinstance(f, np.ndarray):
            np.testing.assert_array_equal(f, s)
    return fast


def _ref_union(spad, t, w):
    """Reference SPAD output: per SPAD, merge overlapping [t, t + w)."""
    is_edge = np.zeros(t.size, bool)
    end = t + w
    merged_end = end.copy()
    for s in np.unique(spad):
        idx = np.flatnonzero(spad == s)
        cur = -1
        for i in idx:
            if cur >= 0 and t[i] < merged_end[cur]:
                merged_end[cur] = max(merged_end[cur], end[i])
            else:
                is_edge[i] = True
                cur = i
    return is_edge, merged_end


@pytest.mark.parametrize("width", [None, 5e-9])  # pulse = dead time, and longer (overlaps)
def test_spad_output_edges_two_paths(width):
    ev = _events(1, width=width)
    d = ev.data
    order = np.lexsort((d["t_s"], d["cycle"], ev.layout.macro_of_spad[d["spad"]]))
    spad = d["spad"][order].astype(np.int64)
    t = d["cycle"][order] * PERIOD + d["t_s"][order]
    w = d["pulse_width_s"][order]
    is_edge, end = _both(_kernels.spad_output_edges, spad, t, w, ev.layout.n_spad)
    ref_edge, ref_end = _ref_union(spad, t, w)
    np.testing.assert_array_equal(is_edge, ref_edge)
    np.testing.assert_allclose(end[is_edge], ref_end[ref_edge], rtol=0, atol=1e-18)
    if width is not None:
        assert (~is_edge).sum() > 0  # the case exercises merging


@pytest.mark.parametrize("or_width", [0.0, 0.7e-9, 4e-9])
def test_or_rising_edges_two_paths(or_width):
    prep = prepare(_events(2))
    state = np.full(prep.n_macro, -np.inf)
    mask = _both(_kernels.or_rising_edges, prep.starts, prep.t_abs, or_width, state)
    ref = np.zeros_like(mask)
    for m in range(prep.n_macro):
        t = prep.t_abs[prep.starts[m] : prep.starts[m + 1]]
        # equal-width pulses: the OR is low at t_i iff the previous edge ended, t_i - t_{i-1} >= w
        ref[prep.starts[m] : prep.starts[m + 1]] = np.concatenate([[True], np.diff(t) >= or_width])
    np.testing.assert_array_equal(mask, ref)


@pytest.mark.parametrize("dnl", [(), (0.3, -0.2, 0.1, -0.2)])
def test_convert_bin_matches_searchsorted(dnl):
    edges = converter_edges(BIN, dnl)
    ts = np.random.default_rng(3).uniform(0, 19e-9, 500)
    got = np.array([_kernels.convert_bin(t, edges) for t in ts])
    slow = np.array([_kernels.convert_bin.py_func(t, edges) for t in ts])
    p = len(edges) - 1
    full = np.concatenate([edges[:-1] + q * p * BIN for q in range(100)])
    ref = np.searchsorted(full, ts, side="right") - 1
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(slow, ref)


def _ref_first_photon(prep, mask, window, n_bins):
    counts = np.zeros((prep.n_macro, n_bins), np.int64)
    for m in range(prep.n_macro):
        sl = slice(prep.starts[m], prep.starts[m + 1])
        cyc, ts, mk = prep.cyc[sl][mask[sl]], prep.ts[sl][mask[sl]], mask[sl][mask[sl]]
        for c in np.unique(cyc):
            t = ts[cyc == c].min()
            if 0 <= c < prep.n_cycles and t < window:
                counts[m, int(t // BIN)] += 1
        del mk
    return counts


@pytest.mark.parametrize("or_width", [0.0, 3e-9])
def test_first_photon_hist_two_paths(or_width):
    prep = prepare(_events(4))
    mask = _kernels.or_rising_edges(prep.starts, prep.t_abs, or_width, np.full(2, -np.inf))
    window, n_bins = 16e-9, 64
    got = _both(
        _kernels.first_photon_hist,
        prep.starts, prep.cyc, prep.ts, mask, window, prep.n_cycles,
        converter_edges(BIN, ()), n_bins, np.zeros((2, n_bins), np.int64),
    )  # fmt: skip
    np.testing.assert_array_equal(got, _ref_first_photon(prep, mask, window, n_bins))
    assert got.sum() > 0


@pytest.mark.parametrize(("k", "conversions"), [(1, 100), (2, 1), (2, 100), (3, 2)])
def test_coincidence_hist_two_paths(k, conversions):
    prep = prepare(_events(5))
    tau, window, n_bins = 1.5e-9, 18e-9, 72
    got = _both(
        _kernels.coincidence_hist,
        prep.starts, prep.cyc, prep.ts, prep.t_abs, k, tau, conversions, window,
        prep.n_cycles, converter_edges(BIN, ()), n_bins, np.full((2, k), -np.inf),
        np.zeros((2, n_bins), np.int64),
    )  # fmt: skip
    ref = np.zeros_like(got)
    for m in range(prep.n_macro):
        sl = slice(prep.starts[m], prep.starts[m + 1])
        t, cyc, ts = prep.t_abs[sl], prep.cyc[sl], prep.ts[sl]
        open_ = np.array([np.sum(t[: i + 1] > t[i] - tau) for i in range(t.size)])
        events = np.flatnonzero(open_ == k)
        used: dict[int, int] = {}
        for i in events:
            if ts[i] < window and used.get(cyc[i], 0) < conversions:
                used[cyc[i]] = used.get(cyc[i], 0) + 1
                ref[m, int(ts[i] // BIN)] += 1
    np.testing.assert_array_equal(got, ref)
    assert got.sum() > 0


@pytest.mark.parametrize(("or_width", "dead"), [(0.0, 0.0), (1e-9, 0.0), (0.0, 4e-9), (1e-9, 2e-9)])
def test_multi_event_hist_two_paths(or_width, dead):
    prep = prepare(_events(6))
    mask = _kernels.or_rising_edges(prep.starts, prep.t_abs, or_width, np.full(2, -np.inf))
    window, n_bins = 18e-9, 72
    got = _both(
        _kernels.multi_event_hist,
        prep.starts, prep.cyc, prep.ts, prep.t_abs, mask, dead, window, prep.n_cycles,
        converter_edges(BIN, ()), n_bins, np.full(2, -np.inf), np.zeros((2, n_bins), np.int64),
    )  # fmt: skip
    ref = np.zeros_like(got)
    for m in range(prep.n_macro):
        free = -np.inf
        for i in range(prep.starts[m], prep.starts[m + 1]):
            if mask[i] and prep.ts[i] < window and prep.t_abs[i] >= free:
                ref[m, int(prep.ts[i] // BIN)] += 1
                free = prep.t_abs[i] + dead
    np.testing.assert_array_equal(got, ref)


def _sample_times(n_cycles, n_bins, skew):
    off = sample_offsets(BIN, 16, skew)
    k = np.arange(n_bins)
    within = (k // 16) * 16 * BIN + off[k % 16]
    return (np.arange(n_cycles)[:, None] * PERIOD + within[None, :]).ravel()


def _ref_level(ev, n_bins, skew, max_level):
    """Brute force: at every sample instant count the SPADs whose merged pulse covers it."""
    d = ev.data
    spad = d["spad"].astype(np.int64)
    t = d["cycle"] * PERIOD + d["t_s"]
    order = np.lexsort((t, spad))
    spad, t, w = spad[order], t[order], d["pulse_width_s"][order]
    is_edge, end = _ref_union(spad, t, w)
    s = _sample_times(ev.n_cycles, n_bins, skew)
    n_macro = ev.layout.n_macro
    level = np.zeros((n_macro, s.size), np.int64)
    for sp in np.unique(spad):
        sel = (spad == sp) & is_edge
        starts, ends = t[sel], end[sel]
        j = np.searchsorted(starts, s, side="right") - 1
        high = (j >= 0) & (ends[np.maximum(j, 0)] > s)
        level[ev.layout.macro_of_spad[sp]] += high
    level = np.minimum(level, max_level)
    return level.reshape(n_macro, ev.n_cycles, n_bins).sum(axis=1)


@pytest.mark.parametrize(
    ("n_bins", "skew", "bits", "width"),
    [
        (80, (), 4, None),  # window = period: pulses run into the next cycle's first bins
        (64, (), 4, None),  # a gap after the window
        (64, tuple(np.linspace(-0.1e-9, 0.12e-9, 16)), 4, None),  # per-phase skew
        (80, (), 1, 5e-9),  # saturation at 1 and self-overlapping pulses
        (72, (), 2, None),
    ],
)
def test_sst_level_hist_two_paths(n_bins, skew, bits, width):
    ev = _events(7, width=width)
    prep = prepare(ev)
    got = _both(
        _kernels.sst_level_hist,
        prep.starts, prep.cyc, prep.ts, prep.dur, PERIOD, prep.n_cycles,
        sample_offsets(BIN, 16, skew), 16 * BIN, n_bins, 2**bits - 1, np.zeros((2, 4), np.int64),
        np.zeros((2, n_bins), np.int64),
    )  # fmt: skip
    np.testing.assert_array_equal(got, _ref_level(ev, n_bins, skew, 2**bits - 1))


@pytest.mark.parametrize(("n_bins", "bits"), [(80, 4), (64, 4), (80, 1)])
def test_sst_edge_hist_two_paths(n_bins, bits):
    ev = _events(8)
    prep = prepare(ev)
    wrap = n_bins * BIN + BIN / 2 >= PERIOD
    got = _both(
        _kernels.sst_edge_hist,
        prep.starts, prep.cyc, prep.ts, prep.n_cycles, sample_offsets(BIN, 16, ()),
        16 * BIN, n_bins, 2**bits - 1, wrap, np.zeros(2, np.int64), np.zeros((2, n_bins), np.int64),
    )  # fmt: skip
    s = _sample_times(ev.n_cycles, n_bins, ())
    ref = np.zeros((prep.n_macro, ev.n_cycles * n_bins), np.int64)
    for m in range(prep.n_macro):
        sl = slice(prep.starts[m], prep.starts[m + 1])
        idx = np.searchsorted(s, prep.t_abs[sl], side="left")
        ok = idx < s.size
        if not wrap:
            ok &= idx // n_bins == prep.cyc[sl]
        np.add.at(ref[m], idx[ok], 1)
    ref = np.minimum(ref, 2**bits - 1).reshape(prep.n_macro, ev.n_cycles, n_bins).sum(axis=1)
    np.testing.assert_array_equal(got, ref)


def _ref_runs(ts, dur, period, offsets, plen, n_bins):
    """k0, k1 of the SST runs from their definition with samples_before (the slow count)."""
    sb = _kernels.samples_before.py_func
    k0 = np.array([sb(t, offsets, plen, n_bins) for t in ts])
    shift = np.floor((ts + dur) / period).astype(np.int64)
    te = ts + dur - shift * period
    k1 = shift * n_bins + np.array([sb(t, offsets, plen, n_bins) for t in te])
    return k0, k1


@pytest.mark.parametrize(
    ("phases", "skew", "n_bins"),
    [
        (16, (), 80),  # no skew: the vectorised count
        (16, (), 64),
        (16, tuple(np.linspace(-0.125e-9, 0.125e-9, 16)), 80),  # skew up to +-b/2
        (16, (0.125e-9,) * 16, 80),  # uniform skew at the limits: samples on the bin edges
        (16, (-0.125e-9,) * 16, 72),
        (12, tuple(np.random.default_rng(5).uniform(-0.12e-9, 0.12e-9, 12)), 72),  # P not 2**k
    ],
)
def test_sst_sample_runs_equal_samples_before(phases, skew, n_bins):
    """The fast sample count is exactly samples_before, also at ties: times on sample
    instants, on bin edges, one ulp either side, ends at and past the period."""
    rng = np.random.default_rng(11)
    offsets = sample_offsets(BIN, phases, skew)
    plen = phases * BIN
    k = np.arange(n_bins + 8)
    inst = (k // phases) * plen + offsets[k % phases]  # sample instants as samples_before sees them
    edges = k * BIN
    special = np.concatenate([inst, edges, [PERIOD, PERIOD - BIN / 2]])
    special = np.concatenate([special, np.nextafter(special, 0), np.nextafter(special, 1)])
    ts = np.concatenate([rng.uniform(0, PERIOD, 3000), special])
    ts = ts[(ts >= 0) & (ts < PERIOD)]
    dur = rng.choice([3e-9, 5e-9, 10e-9, 0.1e-9, 0.0, 1.5 * PERIOD], ts.size)
    # pulses that end exactly on special instants (of this cycle and of the next)
    te = rng.choice(np.concatenate([special, special + PERIOD]), ts.size)
    sel = rng.uniform(size=ts.size) < 0.3
    dur[sel] = np.maximum(te[sel] - ts[sel], 0.0)
    k0, k1 = _both(_kernels.sst_sample_runs, ts, dur, PERIOD, offsets, plen, n_bins)
    r0, r1 = _ref_runs(ts, dur, PERIOD, offsets, plen, n_bins)
    np.testing.assert_array_equal(k0, r0)
    np.testing.assert_array_equal(k1, r1)


def test_sst_level_hist_fast_and_swept_macro_pixels_agree_with_brute_force():
    """One call where some macro-pixels take the unsaturated path and others need the
    saturation sweep (max_level 2 of 4 SPADs): both equal the brute-force count."""
    from detector.events import Events
    from tdc._synthetic import BlockLayout

    lo, hi = _kernels_events(12, 1e6, 0.1), _kernels_events(13, 1.5e8, 6.0)
    data = np.concatenate([lo.data, hi.data])
    data["spad"][lo.data.size :] += 8
    data = data[np.lexsort((data["t_s"], data["cycle"]))]
    ev = Events(data=data, n_cycles=lo.n_cycles, period_s=PERIOD, layout=BlockLayout(4, 4))
    prep = prepare(ev)
    offsets = sample_offsets(BIN, 16, ())
    k0, k1 = _kernels.sst_sample_runs(prep.ts, prep.dur, PERIOD, offsets, 16 * BIN, 80)
    paths = []
    for m in range(prep.n_macro):
        res, _ = _kernels._level_unsaturated(
            prep.starts[m], prep.starts[m + 1], prep.cyc, k0, k1, prep.n_cycles, 80, 2,
            np.zeros(4, np.int64), np.zeros(81, np.int64), np.empty(4, np.int64),
            np.empty(4, np.int64),
        )  # fmt: skip
        paths.append(res)
    assert paths == [True, True, False, False]
    got = _both(
        _kernels.sst_level_hist,
        prep.starts, prep.cyc, prep.ts, prep.dur, PERIOD, prep.n_cycles,
        offsets, 16 * BIN, 80, 2, np.zeros((4, 4), np.int64), np.zeros((4, 80), np.int64),
    )  # fmt: skip
    np.testing.assert_array_equal(got, _ref_level(ev, 80, (), 2))


def _kernels_events(seed, background_cps, signal_photons):
    return synthetic_events(
        rng=np.random.default_rng(seed), n_cycles=60, period_s=PERIOD, n_macro=2,
        spads_per_macro=4, background_cps=background_cps, signal_photons=signal_photons,
        signal_t_s=15e-9, signal_sigma_s=1e-9, dead_time_s=3e-9,
    )  # fmt: skip


@pytest.mark.parametrize("width", [None, 5e-9])
def test_group_edges_puts_nearly_sorted_events_in_place(width):
    """Jitter that carries an avalanche across a cycle border *behind* rows already
    emitted (the detector emits in cycle order before jitter): the kernel's bounded
    insertion sort gives exactly the general path's (stable lexsort) edges."""
    from tdc._prepare import _prepare_unordered

    ev = _events(22, width=width)
    d = ev.data.copy()
    macro = ev.layout.macro_of_spad.astype(np.int64)
    in3 = np.flatnonzero(d["cycle"] == 3)
    in5 = np.flatnonzero(d["cycle"] == 5)
    late2 = d["t_s"][d["cycle"] == 2].max()
    d["t_s"][in3[0]] = -0.5 * (PERIOD - late2)  # to cycle 2, after its last row
    d["t_s"][in3[1]] = -0.9 * PERIOD  # to cycle 2, far behind its last rows
    d["t_s"][in5[-1]] = PERIOD + 0.4 * PERIOD  # to cycle 6, ahead of its first rows
    shift = np.floor(d["t_s"] / PERIOD)
    key = (d["cycle"] + shift) * PERIOD + (d["t_s"] - shift * PERIOD)
    assert np.any(np.diff(key) < 0)  # the input really is out of order
    got = _kernels.group_edges(
        d["cycle"],
        d["spad"],
        d["t_s"],
        d["pulse_width_s"],
        2,
        PERIOD,
        macro,
        ev.layout.n_macro,
        np.empty((d.size, 4), np.int64),
    )
    assert got[0] == 0
    ref = _prepare_unordered(d, 2, PERIOD, macro, ev.layout.n_macro)
    for a, b in zip(got[1:], ref, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("width", [None, 5e-9])
def test_group_edges_equals_the_sorting_path(width):
    """prepare's one-pass kernel (events in contract order) == the general numpy path
    (lexsort, spad_output_edges), with jittered times outside [0, period) that move to
    the neighbouring cycle, and self-overlapping pulses that merge."""
    from detector.events import Events
    from tdc._prepare import _prepare_unordered

    ev = _events(21, width=width)
    d = ev.data.copy()
    rng = np.random.default_rng(4)
    first = np.flatnonzero(d["cycle"] == 3)[:3]
    last = np.flatnonzero(d["cycle"] == 7)[-3:]
    frac = np.array([0.75, 0.5, 0.25])
    gap = PERIOD - d["t_s"][d["cycle"] == 2].max()  # order kept once moved to cycle 2
    d["t_s"][first] = -gap * frac  # jitter before the cycle start
    gap = d["t_s"][d["cycle"] == 8].min()
    d["t_s"][last] = PERIOD + gap * frac[::-1]  # and past its end
    d["t_s"][np.flatnonzero(d["cycle"] == 9)[-1]] = PERIOD  # exactly the period
    got = _both(
        _kernels.group_edges,
        d["cycle"].astype(np.int64), d["spad"], d["t_s"], d["pulse_width_s"], 2, PERIOD,
        ev.layout.macro_of_spad.astype(np.int64), ev.layout.n_macro,
        np.empty((d.size + 3, 4), np.int64),
    )  # fmt: skip
    assert got[0] == 0
    ref = _prepare_unordered(d, 2, PERIOD, ev.layout.macro_of_spad.astype(np.int64), 2)
    for a, b in zip(got[1:], ref, strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    # out of order: the kernel says so, prepare takes the sorting path
    shuffled = d[rng.permutation(d.size)]
    assert _kernels.group_edges(
        shuffled["cycle"], shuffled["spad"], shuffled["t_s"],
        shuffled["pulse_width_s"], 2, PERIOD, ev.layout.macro_of_spad.astype(np.int64), 2,
        np.empty((d.size, 4), np.int64),
    )[0] == 1  # fmt: skip
    prep = prepare(Events(data=shuffled, n_cycles=ev.n_cycles, period_s=PERIOD,
                          layout=ev.layout, first_cycle=2))  # fmt: skip
    for a, b in zip((prep.starts, prep.cyc, prep.ts, prep.t_abs, prep.dur), ref, strict=True):
        np.testing.assert_array_equal(a, b)

    bad = d.copy()
    bad["spad"][5] = ev.layout.n_spad
    with pytest.raises(ValueError, match="outside the layout"):
        prepare(Events(data=bad, n_cycles=ev.n_cycles, period_s=PERIOD, layout=ev.layout))


def test_group_edges_scratch_rows_carry_nothing_between_calls():
    """The caller's scratch (``rows``, reused by ``tdc._prepare`` from call to call) holds
    only this call's rows: a larger one full of another run's rows and of garbage gives
    the edges of a fresh one and of the general path; one too small is refused; the
    per-thread scratch grows to the largest input seen, up to a cap past which a call
    gets a block of its own."""
    from tdc._prepare import _prepare_unordered, _scratch_rows

    ev = _events(23, width=5e-9)
    d = ev.data
    macro = ev.layout.macro_of_spad.astype(np.int64)
    args = (d["cycle"], d["spad"], d["t_s"], d["pulse_width_s"], 0, PERIOD,
            macro, ev.layout.n_macro)  # fmt: skip
    used = np.random.default_rng(5).integers(-(2**62), 2**62, (3 * d.size, 4))
    other = _events(24, n_cycles=80, width=5e-9).data
    _kernels.group_edges(
        other["cycle"], other["spad"], other["t_s"], other["pulse_width_s"],
        0, PERIOD, macro, ev.layout.n_macro, used,
    )  # fmt: skip
    got = _kernels.group_edges(*args, used)
    fresh = _kernels.group_edges(*args, np.empty((d.size, 4), np.int64))
    ref = _prepare_unordered(d, 0, PERIOD, macro, ev.layout.n_macro)
    assert got[0] == fresh[0] == 0
    for a, b, r in zip(got[1:], fresh[1:], ref, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, r)
    with pytest.raises(ValueError, match="rows"):
        _kernels.group_edges(*args, np.empty((d.size - 1, 4), np.int64))
    from tdc._prepare import _SCRATCH_KEEP

    assert _scratch_rows(d.size).shape[0] >= d.size
    kept = _scratch_rows(10 * d.size)
    assert kept.shape[0] >= 10 * d.size
    assert _scratch_rows(d.size) is kept  # kept, not shrunk
    big = _scratch_rows(_SCRATCH_KEEP + 1)  # a one-shot block: the thread keeps its own
    assert big.shape == (_SCRATCH_KEEP + 1, 4)
    assert _scratch_rows(d.size) is kept


@pytest.mark.parametrize("plen", [BIN, 4 * BIN * 1.0000001, 1e-9 / 3, 0.7, 1e-301, 3e300])
def test_periods_from_a_product_equal_the_quotient(plen):
    """The converters' ``floor(ts / plen)`` from ``ts * (1 / plen)`` (``_kernels._periods``)
    is numpy's ``np.floor(ts / plen)`` itself: at every multiple of ``plen`` up to 2^20
    periods and far beyond the product path's range, 1 to 3 ulps either side, inside the
    tie margin, at random, negative, zero, infinite and NaN, and for periods whose inverse
    is subnormal or overflows (the quotient path only)."""
    rng = np.random.default_rng(11)
    k = np.concatenate([np.arange(0, 5400), rng.integers(0, 2**20, 3000), [2.0**31, 2.0**40]])
    with np.errstate(over="ignore"):  # 2^40 x 3e300: inf, one more case
        on = k * plen
    near = [on]
    for n in (1, 2, 3):
        up, down = on.copy(), on.copy()
        for _ in range(n):
            up, down = np.nextafter(up, np.inf), np.nextafter(down, -np.inf)
        near += [up, down]
    tie = (k[:500] + rng.uniform(-2e-5, 2e-5, 500)) * plen  # around the margin of 1e-5
    ts = np.concatenate([*near, tie, -on[:300], rng.uniform(-50, 6000, 3000) * plen,
                         [0.0, -0.0, np.inf, -np.inf, np.nan]])  # fmt: skip
    inv = _kernels._inverse(plen)
    got = np.array([_kernels._periods(t, plen, inv) for t in ts])
    with np.errstate(all="ignore"):
        want = np.floor(ts / plen)
    np.testing.assert_array_equal(got, want)  # NaN where NaN, signs of zeros aside
    assert np.array_equal(np.signbit(got), np.signbit(want))
    if plen in (1e-301, 3e300):
        assert np.isnan(inv)  # the product path is never taken


@pytest.mark.parametrize("dnl", [(), (0.3, -0.2, 0.1, -0.2), (0.45, -0.45, 0.2, -0.2, 0.0)])
def test_convert_bin_at_the_edges_equals_searchsorted(dnl):
    """Times on every bin edge of 40 periods, one ulp either side, and random times."""
    edges = converter_edges(BIN, dnl)
    p = len(edges) - 1
    full = np.concatenate([edges[:-1] + q * edges[-1] for q in range(41)])
    ts = np.concatenate([full, np.nextafter(full, 0), np.nextafter(full, 1),
                         np.random.default_rng(9).uniform(0, 40 * edges[-1], 2000)])  # fmt: skip
    ts = ts[ts >= 0]
    got = np.array([_kernels.convert_bin(t, edges) for t in ts])
    q = np.floor(ts / edges[-1])  # the definition: period, then the DNL bin inside it
    r = ts - q * edges[-1]
    j = np.clip(np.searchsorted(edges, r, side="right") - 1, 0, p - 1)
    np.testing.assert_array_equal(got, q.astype(np.int64) * p + j)
