r"""Expected histograms of the four TDC architectures on an arbitrary bin grid.

Input: a :class:`~expected.macro_pixel.MacroPixelSolution` (each SPAD's
rising-edge probability per step and output level at each instant, jittered),
solved with its grid origin at the bin grid's ``t0_s``. Output: expected
counts per bin *per cycle* (multiply by the number of cycles). The SPADs are
taken as independent (exact without crosstalk; see ``expected.macro_pixel``).

- ``sst`` (level): sample :math:`k` at :math:`t_0 + (k+\tfrac12) b +
  \delta_{k \bmod P}` (``tdc._timing.sample_offsets``); the number of SPADs
  high is Poisson-binomial in the SPADs' levels :math:`p_i(s_k)`, and the bin
  expects :math:`E[\min(H_k, 2^B - 1)]` (exact). ``edge`` mode: the same with
  :math:`p_i` = the probability of an edge of SPAD :math:`i` in
  :math:`(s_{k-1}, s_k]` (exact: at most one edge per SPAD per sample). A skew
  beyond :math:`\pm b/2` reorders the samples: the levels are the same
  (each sample at its own instant); an edge-mode bin takes the edges since the
  sample just before its own in time, stored or not (``_previous_instants``).
- ``first_photon``: the converter arms at :math:`t_0` and converts the first
  OR edge of :math:`[t_0, t_0 + n b)`. With an ideal OR the first edge
  survives to :math:`t` with :math:`\prod_i S_i(t)`, :math:`S_i` each SPAD's
  first-passage survival from its steady state (``first_edge_survival``):
  exact in true time (Coates 1968, J. Phys. E 1, 878, for Poisson inputs, here
  with each SPAD's dead-time renewal process). Jitter moves each SPAD's edges:
  :math:`S_i^J(t) = S_i(t)\,e^{-(\Lambda_i^J(t) - \Lambda_i(t))}`, the change of
  the expected edges in :math:`[t_0, t)` (exact for Poisson edges, first order
  in the jitter over the dead time otherwise). An OR pulse width :math:`w > 0`
  removes, to first order, first edges that merge into an OR pulse started before :math:`t_0`.
- ``multi_event``: an edge of SPAD :math:`i` is an OR rising edge when no
  other SPAD had an edge in the OR width before it (exact for independent
  SPADs whose dead time exceeds the width); the non-paralyzable converter,
  which converts only inside the window, is live when it converted nothing in
  the dead time before, less the OR width just before the edge (no conversion
  there, given the edge). Beyond first order (the OR stream as Poisson): the
  conversions before the edge are weighted with the OR stream's pair
  correlation to it (the SPAD that converted is dead through the converter's
  dead time, exact for independent SPADs with ``d + w <= t_d``), and the
  converter's freeness at each of them is conditioned on the later edge too,
  by the converter's own recursion in the system conditioned on that edge, back
  to where the pair factors end (exact for a stationary Poisson OR stream and at
  a pulse's first conversion); ``_kernels.multi_event_rate``. Second order in
  the chain step: the OR's blocking and the dead time's shares averaged over the
  step with the densities' slopes (``_or_quadrature``, ``dead_span_moments``).
  Crosstalk edges within the OR width or dead time of their source add
  nothing, but leave their target dead (``_multi_event_edges``, first order in the
  pairs, the targets' deadness with two cascade generations,
  ``MULTI_EVENT_CROSSTALK_GENERATIONS``); the SPADs' correlations through crosstalk
  in the OR's blocking and the converter's pair factors are left out (Table II
  crosstalk alone, 100 klux: totals -0.06 +- 0.03 %, docs/expected.md).
- ``coincidence``: the comparator rises on an edge of SPAD :math:`i` when
  exactly :math:`k-1` other SPADs have a window open (Poisson-binomial: exact
  for independent SPADs with dead time >= the window); with one conversion
  per cycle the first rising edge of the window comes from a two-state
  (low/high) chain of the comparator (:func:`_first_crossing`), with several
  the rising edges are taken as Poisson (both first order in the clustering
  of coincidences). Crosstalk: a source's edge and the edge it fires in a
  neighbour ``d`` later are a coincidence by themselves when ``d`` is shorter
  than the window; first order in the crosstalk probabilities, the pair's
  edges replace the independent model's chance of an open window by 1
  (``_kernels.coincidence_crosstalk``).

Bins with DNL (``tdc._timing.converter_edges``) take the integral of the
conversion density over their real edges; the labels stay nominal, as in the
Monte-Carlo.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from expected import _kernels
from expected.macro_pixel import (
    MacroPixelSolution,
    _convolve,
    periodic_cumulative,
    periodic_interp,
)
from tdc._timing import (
    converter_edges,
    in_own_bins,
    sample_instants,
    sample_slots,
    samples_per_cycle,
)
from tdc.params import (
    CoincidenceParams,
    FirstPhotonParams,
    MultiEventParams,
    SstParams,
    TdcParams,
)

__all__ = [
    "BinGrid",
    "EXPECTED_ARCHITECTURES",
    "expected_coincidence",
    "expected_first_photon",
    "expected_multi_event",
    "expected_sst",
    "sst_moments",
]


@dataclass(frozen=True)
class BinGrid:
    """Histogram bins: bin ``k`` covers ``[t0_s + k bin_s, t0_s + (k+1) bin_s)``.

    Attributes
    ----------
    bin_s : float
        Bin width [s].
    n_bins : int
        Bins [-].
    t0_s : float
        Start of bin 0 within the cycle [s] (0 for the Monte-Carlo's TDCs).
    """

    bin_s: float
    n_bins: int
    t0_s: float = 0.0

    @classmethod
    def from_tdc(cls, tdc: TdcParams) -> BinGrid:
        """The grid of the ``[tdc]`` section: ``bin_s``, ``window_s / bin_s`` bins from 0."""
        return cls(bin_s=tdc.bin_s, n_bins=tdc.n_bins)

    @property
    def window_s(self) -> float:
        return self.bin_s * self.n_bins


def _check_origin(sol: MacroPixelSolution, grid: BinGrid) -> None:
    d = (grid.t0_s - sol.origin_s) / sol.period_s
    if abs(d - round(d)) > 1e-9:
        raise ValueError(
            f"the solution's grid origin {sol.origin_s:g} s is not the bin grid's t0_s "
            f"{grid.t0_s:g} s: solve with origin_s=grid.t0_s"
        )


def _tdc_bin_edges(grid: BinGrid, dnl_lsb: tuple[float, ...]) -> np.ndarray:
    """(n_bins + 1,) real bin edges after ``t0_s`` with the converter's DNL [s]."""
    period_edges = converter_edges(grid.bin_s, dnl_lsb)
    p = period_edges.shape[0] - 1
    k = np.arange(grid.n_bins + 1)
    q, j = np.divmod(k, p)
    return q * period_edges[-1] + period_edges[j]


def _sample_times(grid: BinGrid, p: SstParams, period_s: float | None = None) -> np.ndarray:
    """(n_bins,) sample instant of each bin after ``t0_s`` [s]; with ``period_s``, those
    outside ``[0, period_s)`` (a skew beyond the cycle's start or end) taken into it."""
    return sample_instants(grid.bin_s, p.phases, tuple(p.skew_s), grid.n_bins, period_s)


def _previous_instants(grid: BinGrid, p: SstParams, period_s: float) -> np.ndarray:
    """(n_bins,) the sample instant just before each bin's, stored or not, in time order
    (``tdc._timing.sample_slots``; the first of the period's follows the last of the one
    before) [s]: an edge mode bin collects the edges between the two."""
    n_samples = max(samples_per_cycle(grid.bin_s, period_s), grid.n_bins)
    r, bins = sample_slots(grid.bin_s, p.phases, tuple(p.skew_s), grid.n_bins, period_s, n_samples)
    prev = np.concatenate([[r[-1] - period_s], r[:-1]])
    out = np.empty(grid.n_bins)
    stored = bins >= 0
    out[bins[stored]] = prev[stored]
    return out


def sst_moments(
    sol: MacroPixelSolution, p: SstParams | TdcParams, grid: BinGrid
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance per cycle of each SST bin (level or edge mode), (n_bins,) each."""
    p = p if isinstance(p, SstParams) else SstParams.from_tdc(p)
    _check_origin(sol, grid)
    s = _sample_times(grid, p)
    if p.mode == "level":
        prob = periodic_interp(sol.high, sol.dt_s, s)
    else:
        if in_own_bins(grid.bin_s, tuple(p.skew_s)):
            prev = np.concatenate([[s[0] - grid.bin_s], s[:-1]])
        else:  # samples out of index order: the previous instant in time
            s = _sample_times(grid, p, sol.period_s)
            prev = _previous_instants(grid, p, sol.period_s)
        prob = periodic_cumulative(sol.edge, sol.dt_s, s) - periodic_cumulative(
            sol.edge, sol.dt_s, prev
        )
    prob = np.clip(prob, 0.0, 1.0)
    return _kernels.saturated_sum_moments(np.ascontiguousarray(prob.T), p.max_level)


def expected_sst(sol: MacroPixelSolution, p: SstParams | TdcParams, grid: BinGrid) -> np.ndarray:
    """Expected SST bin values per cycle, (n_bins,) [-]."""
    return sst_moments(sol, p, grid)[0]


def expected_first_photon(
    sol: MacroPixelSolution, p: FirstPhotonParams | TdcParams, grid: BinGrid
) -> np.ndarray:
    """Expected first-photon counts per cycle, (n_bins,) [-] (module notes)."""
    p = p if isinstance(p, FirstPhotonParams) else FirstPhotonParams.from_tdc(p)
    _check_origin(sol, grid)
    # each SPAD's survival to its first *jittered* edge: the true-time first passage times
    # exp(-(Lambda_J - Lambda)), the jitter's change of the expected edges in [0, t) (exact
    # for Poisson edges; first order in the jitter over the dead time otherwise). Jitter
    # moves edges, not the first-edge density: in steady light the first jittered edge of
    # the window has the law of the first true one (no loss at the window's start).
    s_true = sol.first_edge_survival()
    lam_t = np.concatenate(
        [np.zeros((sol.n_spad, 1)), np.cumsum([s.edge for s in sol.or_solutions], axis=1)], 1
    )
    lam_j = np.concatenate([np.zeros((sol.n_spad, 1)), np.cumsum(sol.edge_or, axis=1)], 1)
    surv = np.prod(s_true * np.exp(-(lam_j - lam_t)), axis=0)  # (n_steps + 1,)
    dens = surv[:-1] - surv[1:]
    if p.or_width_s > 0.0:
        dens = dens * _or_open_at_start(sol, p.or_width_s)
    # the first edge of [0, window): no wrap of the density into the next cycle
    edges = _tdc_bin_edges(grid, tuple(p.dnl_lsb))
    cum = _plain_cumulative(dens, sol.dt_s, edges)
    return np.diff(cum)


def _plain_cumulative(
    per_step: np.ndarray, dt: float, times: np.ndarray, valid_steps: int | None = None
) -> np.ndarray:
    """Cumulative sum from the origin of a per-step density at ``times`` (clipped to the
    cycle, no wrap), a monotone cubic (PCHIP) between the step boundaries: third order
    for a smooth density, no negative bins at its jumps (Fritsch and Carlson 1980).

    ``valid_steps``: the density is defined up to there (the window's last, partial
    step); beyond it is continued by that step's value, so that the window's end,
    which the bin edges cut inside that step, is not seen as a jump."""
    if valid_steps is not None and 0 < valid_steps < per_step.shape[0]:
        per_step = per_step.copy()
        per_step[valid_steps:] = per_step[valid_steps - 1]
    x = np.clip(np.asarray(times, dtype=np.float64) / dt, 0.0, per_step.shape[0])
    return _kernels.pchip_cumulative(np.ascontiguousarray(per_step, dtype=np.float64), x)


def _or_open_at_start(sol: MacroPixelSolution, width_s: float) -> np.ndarray:
    """Per step: probability that no SPAD edge in (t - w, 0) keeps the OR high at t (t < w)."""
    t = (np.arange(sol.n_steps) + 0.5) * sol.dt_s
    lo = t - width_s
    before = periodic_cumulative(sol.edge_or, sol.dt_s, np.zeros(1))[:, :1] - periodic_cumulative(
        sol.edge_or, sol.dt_s, np.minimum(lo, 0.0)
    )
    return np.prod(1.0 - np.clip(before, 0.0, 1.0), axis=0)


def _window_steps(sol: MacroPixelSolution, window_s: float) -> tuple[int, float]:
    """Steps that convert: every step that starts inside the window (the bin edges then
    cut the density at the window's end exactly); a partial last step's conversions
    beyond the end still count in the dead time (an error of one step's share)."""
    x = window_s / sol.dt_s
    return int(math.ceil(x - 1e-9)), 0.0


@functools.lru_cache(maxsize=64)
def dead_span_moments(dt_s: float, lo_s: float, hi_s: float) -> np.ndarray:
    r"""(3, m): the share of step ``k - m`` inside ``(t - hi, t - lo)`` for ``t`` in step
    ``k`` and its first moments, for densities linear within a step: row 0 the share
    :math:`E[h - l]`, row 1 :math:`E[(\tau - \tfrac12)(h - l)]`, row 2 :math:`E[(h^2 - l^2)/2 -
    (h - l)/2]`, with ``[l, h]`` the part inside in that step's own unit coordinate
    and :math:`\tau` the place of ``t`` in step ``k`` (64-point average). A density
    ``f(t) = f_k (1 + a (tau - 1/2))`` at the edge and ``g = g_j + g'_j (sigma - 1/2)``
    in the earlier step give the step average of ``f(t) int g`` as ``f_k`` times
    ``row0 g_j + a row1 g_j + row2 g'_j`` (second order in the step); read-only, cached (a
    calibration asks for the same few spans at every evaluation).

    >>> dead_span_moments(1.0, 0.0, 1.0).round(4)
    array([[ 0.5   ,  0.5   ,  0.    ],
           [ 0.0833, -0.0833,  0.    ],
           [-0.0833,  0.0833,  0.    ]])
    """
    if hi_s <= lo_s:
        return _readonly(np.zeros((3, 1)))
    m = np.arange(int(math.ceil(hi_s / dt_s)) + 2)
    tau = (np.arange(64) + 0.5) / 64
    u = tau * dt_s
    a = u[:, None] - hi_s
    b = u[:, None] - lo_s
    s0 = -m[None, :] * dt_s
    lo = np.clip((np.maximum(a, s0) - s0) / dt_s, 0.0, 1.0)
    hi = np.clip((np.minimum(b, s0 + dt_s) - s0) / dt_s, 0.0, 1.0)
    ov = np.clip(hi - lo, 0.0, None)
    hi = lo + ov
    mom = np.stack([ov, (tau[:, None] - 0.5) * ov, 0.5 * (hi * hi - lo * lo) - 0.5 * ov])
    return _readonly(mom.mean(axis=1))


def _readonly(x: np.ndarray) -> np.ndarray:
    x.flags.writeable = False
    return x


def _edges_before_mid(
    sol: MacroPixelSolution, width_s: float, edge: np.ndarray | None = None
) -> np.ndarray:
    """(n, n_steps): expected edges of each SPAD in (t_mid - width, t_mid)."""
    edge = sol.edge if edge is None else edge
    return _kernels.window_sums(np.ascontiguousarray(edge), width_s / sol.dt_s)


MULTI_EVENT_CROSSTALK_GENERATIONS = 2
"""Crosstalk cascade generations in the SPAD carriers of the ``multi_event`` model
(``MacroPixelSolution.with_crosstalk_generations``). The SPAD edges the OR sees are the
SPADs' edges less those fired by a neighbour's edge; with one generation the
targets' deadness lacked the crosstalk of crosstalk avalanches (and of the passive
model's hidden re-triggers) while the pairs took their sources from the solution with
crosstalk, so the OR's edges came out low: with Table II crosstalk, passive, 5
photons, an OR width of 0.1 ps and no converter dead time, -0.39 % at 10 klux and
-0.21 % at 100 klux against the Monte-Carlo's (errors 0.04 and 0.02 %, 200 x 3000
cycles, 32 generations); two generations -0.02 % and +0.02 %. A third changes the
totals by +0.02 % (10 klux) and +0.006 % (100 klux), below those errors, for one
more chain solution of the macro-pixel and its neighbours (+1.3 ms of ~6.6 ms a
histogram; ``benchmarks/multi_event_closure.py --variants``, ``--generations``)."""


def _multi_event_edges(sol: MacroPixelSolution, p: MultiEventParams) -> np.ndarray:
    r"""(n, n_steps) SPAD edges the multi-event OR sees.

    A crosstalk edge fired by a macro-pixel neighbour within the OR width or the
    converter dead time of its source adds nothing (it merges into the source's OR
    pulse or falls in the dead time), but the target stays dead after it: the SPADs
    with all crosstalk less the edges fired by a neighbour's edge,
    :math:`e_b - J * \sum_a p_{ab}\, e_a(t - \delta)\, e_b(t) / R_b(t)`
    (``crosstalk_pairs("edge")`` jittered, first order in :math:`p_{ab}`).
    """
    if sol.crosstalk_delay_s > max(p.or_width_s, p.dead_time_s):
        return sol.edge
    _, pb, x = sol.crosstalk_pairs("edge")
    if x.shape[0] == 0:
        return sol.edge_or
    edge = sol.edge.copy()
    _kernels.subtract_rows(edge, pb, _convolve(x, *sol.jitter))  # np.subtract.at, 40x faster
    return np.clip(edge, 0.0, None)


def _or_quadrature(
    sol: MacroPixelSolution, width_s: float, edge: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    r"""The OR's blocking within a step to second order in the step: ``(edge', block)``.

    ``block`` (n, n_steps): each SPAD's expected edges :math:`B_k` in the OR width
    before the step's middle, the edges linear within each step (the sum of uniform
    steps is first order: its end steps miss the density's slope, -0.10 % of a dark
    50-photon pulse's OR edges at 250 ps). ``edge'``: the edges times the step
    average of the blocking over its value at the step's middle, so that
    ``edge' * prod_{k != i} (1 - block)`` is :math:`\int e_i(t) \prod_{k \ne i}
    (1 - B_k(t))\,dt` over the step, each quantity linear within the step (slopes
    from the neighbouring steps; :math:`\tau` the place in the step, :math:`\beta_k =
    dB_k/d\tau = e_k(t) - e_k(t - w)`, :math:`s_k = \beta_k / (1 - B_k)`,
    :math:`S_i = \sum_{k \ne i} s_k`, :math:`\alpha_i` the relative slope of
    :math:`e_i`):

    .. math:: \frac{e'_i}{e_i} = 1 - \frac{\alpha_i S_i}{12}
              + \frac{S_i^2 - \sum_{k \ne i} s_k^2}{24}
              - \sum_{k \ne i} \frac{\beta'_k}{24 (1 - B_k)},

    the last term the window's curvature (:math:`\beta'_k = e'_k(t) - e'_k(t - w)`).
    With it and :func:`dead_span_moments` the dark 50-photon case's conversions at
    250 ps are within 0.004 % of those at 31 ps (before: 0.23 % low, most of s22's
    "closure bias" there).
    """
    n = sol.n_steps
    w = width_s / sol.dt_s
    slope = 0.5 * (np.roll(edge, -1, axis=1) - np.roll(edge, 1, axis=1))
    # the window (k + 1/2 - w, k + 1/2): uniform steps (window_sums) and each end
    # step's slope, int_l^h (sigma - 1/2) d sigma over its part [l, h] inside
    block = _kernels.window_sums(np.ascontiguousarray(edge), w)
    lo = 0.5 - w
    j = math.floor(lo)
    f = lo - j
    k = np.arange(n)
    if j == 0:
        block = block + slope * (0.5 * (0.25 - f * f) - 0.5 * (0.5 - f))
    else:
        block = block - slope / 8.0 + slope[:, (k + j) % n] * (0.5 * f * (1.0 - f))
    block = np.clip(block, 0.0, 1.0 - 1e-9)
    lag = k - w  # the step values at t - w, linear between
    i0 = np.floor(lag).astype(np.int64)
    g = lag - i0
    i0 %= n

    def at_lag(v: np.ndarray) -> np.ndarray:
        return v[:, i0] * (1.0 - g) + v[:, (i0 + 1) % n] * g

    s = (edge - at_lag(edge)) / (1.0 - block)
    big_s = s.sum(axis=0) - s
    s2 = (s * s).sum(axis=0) - s * s
    curv = (slope - at_lag(slope)) / (24.0 * (1.0 - block))
    factor = 1.0 + (big_s * big_s - s2) / 24.0 - (curv.sum(axis=0) - curv)
    return np.clip(edge * factor - slope * big_s / 12.0, 0.0, None), block


def expected_multi_event(
    sol: MacroPixelSolution, p: MultiEventParams | TdcParams, grid: BinGrid
) -> np.ndarray:
    """Expected multi-event counts per cycle, (n_bins,) [-] (module notes)."""
    p = p if isinstance(p, MultiEventParams) else MultiEventParams.from_tdc(p)
    _check_origin(sol, grid)
    sol = sol.with_crosstalk_generations(MULTI_EVENT_CROSSTALK_GENERATIONS)
    # the factors hold at lags whose windows fit in the SPADs' dead time t_d
    # (each SPAD's edges >= t_d apart); beyond it the kernel falls back to first order
    t_d = sol.spad.dead_time_s if sol.spad is not None else 0.0
    edge = _multi_event_edges(sol, p)
    if p.or_width_s > 0.0:
        edge, block = _or_quadrature(sol, p.or_width_s, edge)
    else:
        block = np.zeros_like(edge)
    # a writable copy: numba types a read-only array apart (a second compile)
    moments = dead_span_moments(sol.dt_s, min(p.or_width_s, p.dead_time_s), p.dead_time_s).copy()
    ws, _ = _window_steps(sol, grid.window_s)
    # the pair factors' reach: to the first lag where they no longer hold (the freeness
    # recursion runs back to there), at least the dead time's
    n_lag = max(int(math.ceil((t_d - p.or_width_s) / sol.dt_s + 0.5)) + 1, moments.shape[1])
    lag = np.arange(n_lag + 1) * sol.dt_s
    lag_weight = np.clip((t_d - p.or_width_s - lag) / sol.dt_s + 0.5, 0.0, 1.0)
    conv = _kernels.multi_event_rate(
        np.ascontiguousarray(edge), np.ascontiguousarray(block), moments, ws, lag_weight
    )
    edges = _tdc_bin_edges(grid, tuple(p.dnl_lsb))
    return np.diff(_plain_cumulative(conv, sol.dt_s, edges, ws))


def expected_coincidence(
    sol: MacroPixelSolution, p: CoincidenceParams | TdcParams, grid: BinGrid
) -> np.ndarray:
    """Expected coincidence counts per cycle, (n_bins,) [-] (module notes)."""
    p = p if isinstance(p, CoincidenceParams) else CoincidenceParams.from_tdc(p)
    _check_origin(sol, grid)
    if p.k > sol.n_spad:
        return np.zeros(grid.n_bins)
    open_prob = _edges_before_mid(sol, p.coincidence_window_s)
    rate, low = _kernels.coincidence_rate(
        np.ascontiguousarray(sol.edge), np.ascontiguousarray(open_prob), p.k
    )
    pa, pb, x = sol.crosstalk_pairs("edge")
    width = p.coincidence_window_s - sol.crosstalk_delay_s
    if x.shape[0] and width > 0.0:
        # pairs of a source and its own crosstalk: a coincidence by themselves
        y = _convolve(x, *sol.jitter)  # the target's edges, jittered
        z = _edges_before_mid(sol, width, y)
        d_rate, d_low = _kernels.coincidence_crosstalk(
            pa, pb, np.ascontiguousarray(y), np.ascontiguousarray(z),
            np.ascontiguousarray(open_prob), np.ascontiguousarray(sol.edge), p.k,
        )  # fmt: skip
        rate = np.maximum(rate + d_rate, 0.0)
        low = np.clip(low + d_low, 0.0, 1.0)
    ws, _ = _window_steps(sol, grid.window_s)
    inside = np.arange(sol.n_steps) < ws
    if p.conversions == 1:
        conv = _first_crossing(rate, low, inside)
    else:  # several conversions: rising edges taken as Poisson (first order)
        rate = rate * inside
        before = np.concatenate([[0.0], np.cumsum(rate)[:-1]]) + 0.5 * rate
        conv = rate * special.gammaincc(p.conversions, before)
    edges = _tdc_bin_edges(grid, tuple(p.dnl_lsb))
    return np.diff(_plain_cumulative(conv, sol.dt_s, edges, ws))


def _first_crossing(rate: np.ndarray, low: np.ndarray, inside: np.ndarray) -> np.ndarray:
    r"""First comparator rising edge of the window, per step: a two-state chain.

    The comparator is low (:math:`L`) or high (:math:`H`); it rises with the
    hazard :math:`\rho/P_{low}` and falls with :math:`\rho/P_{high}` (in a
    stationary stretch as many falls as rises), :math:`\rho` the rising-edge
    rate of :func:`expected._kernels.coincidence_rate`. The converter arms at
    the window start with :math:`L = P_{low}(0)`: a comparator already high
    must fall before it can rise. First order: the comparator is taken as
    Markov in its two states.
    """
    n = rate.shape[0]
    conv = np.zeros(n)
    p_up = -np.expm1(-rate / np.maximum(low, 1e-300))
    p_dn = -np.expm1(-rate / np.maximum(1.0 - low, 1e-300))
    _kernels.two_state_first_crossing(p_up, p_dn, float(low[0]), inside, conv)
    return conv


EXPECTED_ARCHITECTURES = {
    "first_photon": expected_first_photon,
    "coincidence": expected_coincidence,
    "multi_event": expected_multi_event,
    "sst": expected_sst,
}
"""Name -> ``(solution, params, grid) -> expected counts per cycle``."""
