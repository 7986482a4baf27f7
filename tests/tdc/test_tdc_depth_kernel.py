"""The depth kernel (tdc._kernels.peak_rows) against the numpy form it replaced, bit for bit.

``_find_peak_numpy`` below is the array implementation of the peak search,
flank background and iterated CMM that ``tdc.depth`` used before the numba
kernel (full-length cumulative sums, ``take_along_axis``, row sums). The
kernel reproduces its floating-point operations in the same order (sequential
prefix sums as ``np.cumsum``, numpy's pairwise summation for the window
sums), so the two agree exactly, on integer counts and on float (Coates) ones.
"""

from __future__ import annotations

import numpy as np
import pytest

import tdc
from tdc import _kernels
from tdc._synthetic import synthetic_events
from tdc.depth import _armed, _window_bins, coates_correction

PERIOD = 1 / 12e6


def _find_peak_numpy(hist, values, eff, params, iterations=6):
    """The former numpy _find_peak, up to the test statistics."""
    n_macro, n = values.shape
    n_w = _window_bins(hist, params)
    rows = np.arange(n_macro)
    b = hist.bin_s
    centres = hist.bin_centres_s

    def csum(a):
        return np.concatenate([np.zeros((n_macro, 1)), np.cumsum(a, axis=1)], axis=1)

    cs = csum(values)
    sums = cs[:, n_w:] - cs[:, : n - n_w + 1]
    j0 = np.argmax(sums, axis=1)
    lo = np.maximum(j0 - n_w, 0)
    hi = np.minimum(j0 + 2 * n_w, n)
    n_f = (j0 - lo) + (hi - j0 - n_w)

    def flank(c):
        return (c[rows, j0] - c[rows, lo]) + (c[rows, hi] - c[rows, j0 + n_w])

    with np.errstate(divide="ignore", invalid="ignore"):
        bg = np.where(n_f > 0, flank(cs) / np.maximum(n_f, 1), 0.0)
        margin = n_w // 2 + 2
        idx = j0[:, None] + np.arange(-margin, n_w + margin)
        inside = (idx >= 0) & (idx < n)
        idx = np.clip(idx, 0, n - 1)
        net_loc = np.where(inside, np.take_along_axis(values, idx, axis=1) - bg[:, None], 0.0)
        t_loc = centres[idx]
        lo_loc = idx * b
        centre = (j0 + 0.5 * n_w) * b
        half = 0.5 * n_w * b
        for _ in range(iterations):
            w = np.clip(
                np.minimum(lo_loc + b, (centre + half)[:, None])
                - np.maximum(lo_loc, (centre - half)[:, None]),
                0.0,
                b,
            )
            net = (w * net_loc).sum(axis=1) / b
            moment = (w * net_loc * t_loc).sum(axis=1) / b
            new = np.where(net > 0, moment / np.where(net > 0, net, 1.0), centre)
            centre = np.clip(new, half, n * b - half)
        centroid = np.where(net > 0, centre, np.nan)
        ce = csum(eff)
        w_e = ce[rows, j0 + n_w] - ce[rows, j0]
        f_e = flank(ce)
    return j0, n_f, bg, net, centroid, w_e, f_e


@pytest.fixture(scope="module")
def histograms():
    """Lab-timing histograms of all four architectures: 4 macro-pixels, strong return, 3 MHz
    background, plus one macro-pixel without any counts."""
    ev = synthetic_events(
        rng=np.random.default_rng(2), n_cycles=2000, period_s=PERIOD, n_macro=4,
        background_cps=3e6, signal_photons=4.0, signal_t_s=41.3e-9, signal_sigma_s=1.7e-9,
        dead_time_s=10e-9,
    )  # fmt: skip
    return tdc.run_architectures(ev, tdc.TdcParams(bin_s=250e-12, window_s=80e-9, sst_bits=4))


@pytest.mark.parametrize("name", list(tdc.ARCHITECTURES))
@pytest.mark.parametrize("kind", ["counts", "coates", "float"])
def test_peak_rows_equals_the_numpy_form(histograms, name, kind):
    h = histograms[name]
    params = tdc.DepthParams()
    counts = h.counts.copy()
    counts[2] = 0  # an empty row: no peak, NaN centroid
    n_w = _window_bins(h, params)
    cs = np.empty(counts.shape[1] + 1)  # float counts' prefix-sum row (None: integers)
    if kind == "counts":  # the cmm path: integer counts, eff = counts / L
        values, eff, cs, div = counts, None, None, h.counts_per_event
    elif kind == "coates":  # float values with their own Poisson-equivalent counts
        values = coates_correction(counts, h.n_cycles)
        eff = values * _armed(counts.astype(float), h.n_cycles) / h.n_cycles
        div = 1.0
    else:  # float counts (a Histogram built by hand), eff = values / L
        values = counts.astype(np.float64) * 0.37
        eff, div = None, h.counts_per_event
    fast = _kernels.peak_rows(values, cs, eff, div, n_w, h.bin_s, 6)
    slow = _kernels.peak_rows.py_func(values, cs, eff, div, n_w, h.bin_s, 6)
    vf = values.astype(np.float64)
    ref = _find_peak_numpy(h, vf, vf / div if eff is None else eff, params)
    for f, s, r in zip(fast, slow, ref, strict=True):
        np.testing.assert_array_equal(f, r)
        np.testing.assert_array_equal(s, r)
    assert np.isnan(fast[4][2]) and np.isfinite(fast[4][[0, 1, 3]]).all()


@pytest.mark.parametrize("n", [*range(1, 140), 255, 256, 257, 300, 1000, 5333])
def test_pairwise_sum_is_numpy_sum(n):
    """numpy's pairwise summation, bit for bit (blocks of 128, eight accumulators)."""
    a = np.random.default_rng(n).normal(size=n + 3) * 10.0 ** np.random.default_rng(1).uniform(
        -3, 6, size=n + 3
    )
    assert _kernels.pairwise_sum(a, 3, n) == a[3:].sum()
    assert _kernels.pairwise_sum(a, 0, n) == a[:n].sum()
