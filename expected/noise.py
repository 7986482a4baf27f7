r"""Noise model of the histograms for a fit: covariance, a near-independent transform, a GOF test.

Over :math:`N` free-running cycles the histograms are sums over cycles that
are independent to a very good approximation (a cycle remembers the previous
one only through the SPADs' state at its start: the chain's second
eigenvalue, small), so every covariance is :math:`N` times a per-cycle one.

- ``first_photon``: one conversion at most per cycle, so the counts are
  multinomial: :math:`C = N(\mathrm{diag}\,p - p p^T)` (exact for independent cycles).
- ``multi_event``, ``coincidence``: Poisson, :math:`C = N\,\mathrm{diag}\,\mu`
  (first order: neglects the converter's dead time, which anti-correlates
  bins within it and lowers the variance by about the fraction of edges it
  drops; ``coincidence`` with one conversion per cycle is multinomial too).
- ``sst`` (level): every pulse raises all the samples it spans, so bins are
  correlated over a pulse width. The correlation is that of Poisson pulses of
  width :math:`h` (two samples :math:`s_k \le s_l` share the pulses that start
  in :math:`(s_l - h, s_k]`: :math:`\rho_{kl} = E(s_l - h, s_k) /
  \sqrt{E(s_k - h, s_k) E(s_l - h, s_l)}`, :math:`E` the expected edges of
  all SPADs), and the variances are the exact saturated per-sample ones
  (``architectures.sst_moments``, Poisson-binomial): :math:`C = N\,
  \mathrm{diag}(\sigma)\,\rho\,\mathrm{diag}(\sigma)`, positive
  semi-definite by construction. First order: the dead time makes a SPAD's
  pulses sub-Poisson, and re-triggered passive pulses are longer than
  :math:`h`.
- :func:`sst_difference`: the transform to nearly independent counts.
  :math:`D_k = H_k - H_{k-1}` is the number of pulses that start minus the
  number that end between two samples; each pulse contributes only at its two
  ends, so the correlation left is between bins one pulse width apart.

:func:`chi2_test` is the generalised chi-square :math:`r^T C^{-1} r` of the
residual, referred to :math:`\chi^2_{n}` (Gaussian limit of the counts).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import linalg, stats

from expected import _kernels, _sst_cov
from expected.architectures import BinGrid, _sample_times, sst_moments
from expected.macro_pixel import MacroPixelSolution, periodic_cumulative
from spadbase.errors import ParameterError
from tdc.params import CoincidenceParams, SstParams, TdcParams

if TYPE_CHECKING:
    from detector.params import SpadParams

__all__ = [
    "GofResult",
    "architecture_gof",
    "merge_matrix",
    "chi2_test",
    "multinomial_covariance",
    "poisson_covariance",
    "sst_covariance",
    "sst_difference",
    "sst_difference_covariance",
    "sst_level_covariance",
    "whitening",
]


def multinomial_covariance(expected_per_cycle: np.ndarray, n_cycles: int) -> np.ndarray:
    """Covariance of a one-conversion-per-cycle histogram over ``n_cycles`` cycles."""
    p = np.asarray(expected_per_cycle, dtype=np.float64)
    return n_cycles * (np.diag(p) - np.outer(p, p))


def poisson_covariance(expected_per_cycle: np.ndarray, n_cycles: int) -> np.ndarray:
    """Diagonal Poisson covariance ``N diag(mu)``."""
    return np.diag(n_cycles * np.asarray(expected_per_cycle, dtype=np.float64))


def sst_covariance(
    sol: MacroPixelSolution, p: SstParams | TdcParams, grid: BinGrid, n_cycles: int
) -> np.ndarray:
    """Covariance of the SST level histogram over ``n_cycles`` cycles (module notes)."""
    p = p if isinstance(p, SstParams) else SstParams.from_tdc(p)
    s = _sample_times(grid, p)
    h = sol.tables.high_s
    # Poisson pulses of width h: samples s_k <= s_l share the pulses starting in (s_l - h, s_k]
    edges_all = sol.edge.sum(0)
    cum_s = periodic_cumulative(edges_all, sol.dt_s, s)
    cum_sh = periodic_cumulative(edges_all, sol.dt_s, s - h)
    lo, hi = np.minimum.outer(s, s), np.maximum.outer(s, s)
    ki = np.where(s[:, None] <= s[None, :], np.arange(s.size)[:, None], np.arange(s.size)[None, :])
    li = np.where(s[:, None] <= s[None, :], np.arange(s.size)[None, :], np.arange(s.size)[:, None])
    shared = np.where(hi - lo < h, np.clip(cum_s[ki] - cum_sh[li], 0.0, None), 0.0)
    d = np.sqrt(np.maximum(np.diag(shared), 1e-300))
    corr = shared / np.outer(d, d)
    var = sst_moments(sol, p, grid)[1]
    sd = np.sqrt(var)
    return n_cycles * corr * np.outer(sd, sd)


def sst_difference(h: np.ndarray) -> np.ndarray:
    """Onsets minus ends between samples, ``D_k = H_k - H_{k-1}`` (``D_0 = H_0``)."""
    h = np.asarray(h, dtype=np.float64)
    return np.diff(h, axis=-1, prepend=0.0)


def sst_difference_covariance(
    sol: MacroPixelSolution,
    p: SstParams | TdcParams,
    grid: BinGrid,
    n_cycles: int,
    *,
    method: str = "chain",
    crosstalk: str = "response",
    spad: SpadParams | None = None,
) -> np.ndarray:
    r"""Covariance of :func:`sst_difference` of the SST level histogram.

    ``method="chain"`` (default): :math:`A C A^T` with :math:`C` =
    :func:`sst_level_covariance` and :math:`A` the differencing matrix (exact for
    independent SPADs, saturation included; null p-values uniform, docs/expected.md).
    ``method="pulses"``: the older closed form below (saturation neglected, the O(a^2)
    covariances of one SPAD's pulses left out: null chi2/dof 6-11 % high). ``crosstalk``:
    which crosstalk pairs the chain method counts, ``spad`` the jitter it takes
    (:func:`sst_level_covariance`).

    Each pulse adds +1 to :math:`D` between the two samples where it starts
    and -1 a pulse width :math:`h` later, where it ends. With the starts of
    one SPAD at most one per sample interval (probability :math:`a_k`, the
    edges in :math:`(s_{k-1}, s_k]`) and taken as uncorrelated across
    intervals (their :math:`O(a^2)` covariances left out),

    .. math:: C = N \sum_k a_k\, (e_k - e_{k+L})(e_k - e_{k+L})^T, \qquad L = h / b,

    a fractional :math:`L` sharing :math:`a_k` between its two neighbours
    (a pulse that ends after the last sample contributes its start only).
    Positive semi-definite by construction; exact for fixed-width pulses
    (non-paralyzable, and passive or paralyzable pulses that are not
    re-triggered) with small :math:`a`. Re-triggered pulses end later: the
    start-end covariance is scaled by :math:`e^{-\bar n_r}`, :math:`\bar n_r`
    the mean re-triggers per pulse (avalanches minus rising edges, per edge),
    their ends kept as uncorrelated variance (first order).
    """
    if method == "chain":
        c = sst_level_covariance(sol, p, grid, n_cycles, crosstalk=crosstalk, spad=spad)
        # D = A H, A = I - (subdiagonal): A C A^T without forming A
        d = c.copy()
        d[1:, :] -= c[:-1, :]
        e = d.copy()
        e[:, 1:] -= d[:, :-1]
        return e
    if method != "pulses":
        raise ValueError(f"method {method!r}: 'chain' or 'pulses'")
    p = p if isinstance(p, SstParams) else SstParams.from_tdc(p)
    s = _sample_times(grid, p)
    n = s.size
    lag = sol.tables.high_s / grid.bin_s
    lo = int(np.floor(lag))
    # starts between consecutive samples, and before the window for the pulses
    # that end inside it (nominal spacing there)
    before = s[0] - grid.bin_s * np.arange(lo + 2, 0, -1)
    t = np.concatenate([before, s])
    prev = np.concatenate([[t[0] - grid.bin_s], t[:-1]])
    a = np.clip(
        periodic_cumulative(sol.edge, sol.dt_s, t) - periodic_cumulative(sol.edge, sol.dt_s, prev),
        0.0,
        1.0,
    ).sum(axis=0)
    m0 = before.size  # index of sample 0 in t
    # share of pulses of exactly h: re-triggered ones (passive, paralyzable) end later,
    # by an amount the model does not carry; their ends are taken as uncorrelated
    av, ed = float(sol.avalanche.sum()), float(sol.edge.sum())
    fixed = math.exp(-max(av - ed, 0.0) / ed) if ed > 0.0 else 1.0
    if sol.tables.fixed_width:  # a fixed pulse after each edge: re-triggers do not extend it
        fixed = 1.0
    c = np.zeros((n, n))
    for j, w in ((lo, 1.0 - (lag - lo)), (lo + 1, lag - lo)):
        if w <= 0.0:
            continue
        for m in range(t.size):
            st, en = m - m0, m - m0 + j  # window indices of the start and of the end
            v = w * a[m]
            if 0 <= st < n:
                c[st, st] += v
            if 0 <= en < n:
                c[en, en] += v
                if 0 <= st:
                    c[st, en] -= fixed * v
                    c[en, st] -= fixed * v
    return n_cycles * c


def _jitter_nodes(sol_spad: SpadParams | None, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature of the jitter ``G + B E`` (docs/detector.md 3.7) as shifts [steps] and
    weights: 7-point Gauss-Hermite for ``G``, times 8-point Gauss-Laguerre for ``E``."""
    if sol_spad is None:
        return np.zeros(1), np.ones(1)
    sigma = sol_spad.jitter_sigma_s
    f, tau = sol_spad.jitter_tail_fraction, sol_spad.jitter_tail_tau_s
    if sigma > 0.0:
        x, w = np.polynomial.hermite_e.hermegauss(7)
        g_x, g_w = sigma * x, w / w.sum()
    else:
        g_x, g_w = np.zeros(1), np.ones(1)
    shifts, weights = [g_x], [(1.0 - f) * g_w]
    if f > 0.0 and tau > 0.0:
        y, v = np.polynomial.laguerre.laggauss(8)
        shifts.append((g_x[:, None] + tau * y[None, :]).ravel())
        weights.append(f * (g_w[:, None] * (v / v.sum())[None, :]).ravel())
    return np.concatenate(shifts) / dt_s, np.concatenate(weights)


def sst_level_covariance(
    sol: MacroPixelSolution,
    p: SstParams | TdcParams,
    grid: BinGrid,
    n_cycles: int,
    *,
    spad: SpadParams | None = None,
    n_lag: int = 1,
    tol: float = 1e-6,
    crosstalk: str = "response",
) -> np.ndarray:
    r"""Covariance of the SST level histogram over ``n_cycles`` free-running cycles, from the
    two-time joint probabilities of each SPAD's output (``expected._sst_cov``).

    Each SPAD's indicator :math:`X_i(s)` (output high at sample :math:`s`) has the
    per-cycle covariance :math:`c_i(s, t) = P(X_i(s) X_i(t)) - p_i(s) p_i(t)`, the joint
    probability from the same chain as the mean: term 1 (the same pulse covers both
    samples: its last avalanche in :math:`(t-h, s]` and none in :math:`(s, t]`), term 2
    (a later avalanche, propagated through the chain: successive pulses, re-triggers,
    restarts, afterpulses, the dead time's sub-Poisson train). The SPADs are independent
    and the cycles a stationary sequence, so

    .. math:: C = N\,C_0 + \sum_{c=1}^{n_{lag}} (N - c)\,(C_c + C_c^T),
              \qquad C_c = \sum_i c_i(s \in \text{cycle } 0,\ t \in \text{cycle } c),

    (e.g. Brockwell and Davis, *Time Series*, 1991, eq. 7.1.1 for the variance of a sum
    of a stationary sequence). Saturation at :math:`L = 2^B - 1`: for every pair that
    involves a sample with :math:`P(S > L) > 10^{-12}` the covariance of
    :math:`\min(S, L)` is the exact one of the bivariate Poisson-binomial of the
    SPADs' 2 x 2 joint tables (``_sst_cov.saturated_pair_cov``). Jitter: a common shift
    of both samples in term 1 (exact for one pulse), none in term 2 (first order).
    Crosstalk (``crosstalk="response"``, the default; first order in the link, the
    SPADs otherwise independent): an avalanche of ``a`` sends ``b`` one more carrier with
    probability :math:`p_{ab}`, ``d`` later, so :math:`E[X_b(t) \mid N_a] = p_b(t) +
    p_{ab} \sum_u N_a(u)\,G_b(t; u + d)` and

    .. math:: \mathrm{Cov}(X_a(s), X_b(t)) = p_{ab} \sum_u \mathrm{Cov}(X_a(s), N_a(u))
              \, G_b(t; u + d),

    :math:`N_a(u)` the avalanche of ``a`` in step ``u`` (its covariance with the output
    from the same chain columns as term 2, and from a restart in step ``u`` for the
    samples after it) and :math:`G_b(t; u)` the change of ``b``'s level at ``t`` by one
    more carrier in step ``u`` (``_sst_cov.carrier_response``: the carrier triggers from
    ``b``'s state; the restarted SPAD minus the one it replaces, both propagated by the
    chain). This carries what counting pairs as two new pulses left out: the source's
    pulse is negative before and after its own avalanche (the SPAD was ready, then
    dead), and a target already high, or about to fire on its own, gains little. With
    the cascades (a fired neighbour fires its own, prompt: :math:`P (I - D_u P)^{-1}`,
    :math:`D_u` the target's trigger probability) and the siblings (two neighbours of
    one avalanche) of the macro-pixel's own SPADs (``_response_pairs``). The responses
    are followed ``PAIRS_BAND_STEPS`` past the pulse width and tapered; no jitter
    (independent between the two SPADs), no saturation. Null chi2/dof on 200 replicas
    (``benchmarks/null_pvalues.py``, Table II): bright passive return 0.995 +- 0.011, 10
    klux 1.008 +- 0.006 (1.002 with calibrate's cascaded mean), 1.000 with the crosstalk
    off (docs/calibration.md, s24). For the paralyzable model (its restarts fire no
    neighbour) the edge pairs below are taken instead.
    ``crosstalk="edge"`` (s21-s23): a source's pulse and the pulse it fires on a neighbour
    ``d`` later added as two new pulses of width :math:`h`
    (``_sst_cov.crosstalk_pairs_cov``), for the pairs that open a pulse on both SPADs, a
    rising edge of each (:math:`x_{ab}(k) = p_{ab}\,e_a(k-d)\,e_b(k)/R_b(k)`, :math:`e`
    the rising edges, :math:`R` the carriers): null chi2/dof 0.961 +- 0.011 and 0.978 +-
    0.006 on the same replicas (too large a covariance where the outputs are likely high
    already). ``crosstalk="avalanche"``, every avalanche of both (the s20 model): 0.934.

    Parameters
    ----------
    sol : MacroPixelSolution
        Solved with its origin at ``grid.t0_s``.
    p : SstParams or TdcParams
    grid : BinGrid
    n_cycles : int
    spad : SpadParams, optional
        For the jitter; default the solution's own (``sol.spad``).
    n_lag : int
        Cycles after a sample whose samples it is correlated with (1: the next cycle;
        measured: lag 2 changes chi2/dof by < 1e-4 in the lab timing, docs/expected.md).
    tol : float
        A column's state is taken as relaxed when it is within ``tol`` (relative) of its
        mass times the unconditional state.
    crosstalk : {"response", "edge", "avalanche", "none"}
        The crosstalk pairs' covariance (above): the response to one more carrier
        (default), pairs of rising edges or of avalanches as new pulses, or none (left
        out, for comparison).

    Returns
    -------
    (n_bins, n_bins) ndarray
    """
    p = p if isinstance(p, SstParams) else SstParams.from_tdc(p)
    if p.mode != "level":
        raise ValueError("sst_level_covariance: the level mode only (edge mode is Poisson-like)")
    if sol.tables.fixed_width:
        raise ParameterError(
            "spad.pulse_width_s",
            sol.tables.high_s,
            reason="> 0 with the passive or paralyzable model: the SST level covariance of "
            "a fixed output pulse is not modelled (docs/expected.md 6)",
        )
    dt = sol.dt_s
    s_abs = _sample_times(grid, p, sol.period_s) / dt  # in [0, period): a skew may leave it
    order = np.argsort(s_abs, kind="stable")
    s = np.ascontiguousarray(s_abs[order])
    ns = s.size
    t = sol.tables
    hc = t.high_s / dt
    shifts, weights = _jitter_nodes(spad if spad is not None else sol.spad, dt)
    depth = int(np.ceil(hc + np.max(np.abs(shifts)))) + 4
    c_lag = np.zeros((n_lag + 1, ns, ns))
    later = np.triu(np.ones((ns, ns), dtype=bool), 1)  # s sorted: later or tied, b > a
    # per-SPAD joint tables are kept only if some sample can saturate
    prob_mean = np.clip(periodic_interp_levels(sol, s * dt), 0.0, 1.0)  # (n_spad, ns)
    sat = _saturation_probability(prob_mean, p.max_level) > 1e-12
    keep = bool(np.any(sat))
    p11_rows: list[np.ndarray] = []
    marg: list[np.ndarray] = []
    if crosstalk not in ("response", "edge", "avalanche", "none"):
        raise ValueError(f"crosstalk {crosstalk!r}: 'response', 'edge', 'avalanche' or 'none'")
    if crosstalk == "response" and t.paralyzable:
        crosstalk = "edge"  # its restarts fire no neighbour: the response is not modelled
    response = crosstalk == "response" and sol.crosstalk_pairs("edge")[0].size > 0
    band = min(int(np.ceil(hc)) + PAIRS_BAND_STEPS, sol.n_steps - 1)
    taper = max(band // 3, 1)
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    classes: dict[bytes, int] = {}
    cls = np.empty(sol.n_spad, np.int64)
    resp: list[tuple[np.ndarray, ...]] = []  # per class: kav, KB, G, D, nu
    first = np.zeros(0, np.int64)
    for i in range(sol.n_spad):
        rk = np.ascontiguousarray(sol.carriers[i], dtype=np.float64)
        key = rk.tobytes()
        if key not in cache:
            u0, tail0 = sol.solutions[i].state
            u0, tail0 = np.ascontiguousarray(u0), np.ascontiguousarray(tail0)
            kav = np.zeros((ns, band + 1) if response else (0, 0))
            t2, p_c, _ = _sst_cov.term2(
                rk, t.cl, t.ea, t.ap_rate, t.ap_rho, t.ap_cin, t.tail_kappa, t.tail_rho,
                t.tail_cin, u0, tail0, s, hc, n_lag, tol, kav, band, taper,
            )  # fmt: skip
            if response:
                g_r, kb, first, d_trig, nu = _sst_cov.carrier_response(
                    rk, t.cl, t.ea, t.ap_rate, t.ap_rho, t.ap_cin, t.tail_kappa, t.tail_rho,
                    t.tail_cin, u0, tail0, s, hc, band, taper, tol,
                )  # fmt: skip
                resp.append((kav, kb, g_r, d_trig, nu))
            classes[key] = len(classes)
            aval = np.ascontiguousarray(sol.solutions[i].avalanche)
            log_s = _sst_cov.diag_log_survival(rk, t.cl, t.ea, depth)
            joint = np.empty_like(t2)
            for c in range(n_lag + 1):
                t1 = _sst_cov.term1(s, c, aval, log_s, rk, t.cl, t.ea, hc, shifts, weights)
                joint[c] = t1 + t2[c]
            cache[key] = (joint, p_c)
        cls[i] = classes[key]
        joint, p_c = cache[key]
        pp = np.outer(p_c, p_c)
        c0 = np.where(later, joint[0] - pp, 0.0)
        c_lag[0] += c0 + c0.T + np.diag(np.diag(joint[0]) - p_c * p_c)
        for c in range(1, n_lag + 1):
            c_lag[c] += joint[c] - pp
        if keep:
            # P11 for every (sample, sample, lag), symmetric within the cycle
            j0 = np.where(later, joint[0], 0.0)
            j0 = j0 + j0.T + np.diag(np.diag(joint[0]))
            p11_rows.append(np.concatenate([j0[None], joint[1:]], axis=0))
            marg.append(np.diag(joint[0]).copy())
    if keep:
        _saturate(c_lag, np.stack(p11_rows), np.stack(marg), sat, p.max_level)
    # crosstalk (first order in the link, unsaturated): the response to one more carrier,
    # or the pairs as new pulses (edge, avalanche)
    if response:
        mx = _response_pairs(sol, s, first, band, taper, cls, resp, n_lag)
        blk = [mx[:, c * ns : (c + 1) * ns] for c in range(2 * n_lag + 1)]
        c_lag[0] += blk[n_lag] + blk[n_lag].T
        for c in range(1, n_lag + 1):
            c_lag[c] += blk[n_lag + c] + blk[n_lag - c].T
    x = (sol.crosstalk_pairs(crosstalk)[2] if crosstalk in ("edge", "avalanche")
         else np.zeros((0, 0)))  # fmt: skip
    if x.shape[0]:
        x_tot = np.ascontiguousarray(x.sum(axis=0))
        d = sol.crosstalk_delay_s / dt
        for c in range(n_lag + 1):
            cx = _sst_cov.crosstalk_pairs_cov(s, c, x_tot, hc, d)
            if c == 0:
                cx = np.where(later, cx, 0.0)
                c_lag[0] += cx + cx.T + np.diag(_sst_cov.crosstalk_pairs_cov(s, 0, x_tot, hc, d)
                                                .diagonal())  # fmt: skip
            else:
                c_lag[c] += cx
    total = n_cycles * c_lag[0]
    for c in range(1, n_lag + 1):
        total += max(n_cycles - c, 0) * (c_lag[c] + c_lag[c].T)
    inv = np.empty_like(order)
    inv[order] = np.arange(ns)
    return total[np.ix_(inv, inv)]


def _response_pairs(
    sol: MacroPixelSolution,
    s: np.ndarray,
    first: np.ndarray,
    band: int,
    taper: int,
    cls: np.ndarray,
    resp: Sequence[tuple[np.ndarray, ...]],
    n_lag: int,
) -> np.ndarray:
    r"""The crosstalk pairs' covariance ``M`` of :func:`sst_level_covariance`
    (``_sst_cov.response_pairs_cov``; the covariance is ``M + M^T`` by lag).

    Per class of SPAD ``resp`` holds ``(kav, KB, G, D, nu)`` (``_sst_cov.term2``,
    ``_sst_cov.carrier_response``). Two terms, both over the macro-pixel's own SPADs:

    - a source's output and the carriers its avalanche sends, with the cascades
      (prompt: a fired neighbour fires its own, in the same step): the carriers that
      reach ``b`` from an avalanche of ``a`` in step ``u`` are
      :math:`[P (I - \mathrm{diag}(D_u) P)^{-1}]_{ab}`, :math:`P` the crosstalk
      probabilities (:math:`P + P D P + \dots`, the geometric series of the generations);
    - two neighbours of one source (siblings): :math:`\mathrm{Cov}(X_c(s), X_b(t)) =
      \sum_u \sum_a \nu_a(u)\,p_{ac} p_{ab}\,G_c(s; u) G_b(t; u)` (one avalanche's
      carriers to both; its covariance with itself is :math:`\nu_a`).
    """
    ns = s.size
    n = sol.n_steps
    p_in = np.asarray(sol.crosstalk_in, dtype=np.float64)
    n_sp = p_in.shape[0]
    r_max = max(r[2].shape[1] for r in resp)
    kav, kb, g_r = (np.zeros((len(resp), *shape)) for shape in
                    ((ns, band + 1), (n, r_max), (n, r_max)))  # fmt: skip
    for c_i, arrs in enumerate(resp):
        for dst, arr in zip((kav, kb, g_r), arrs[:3], strict=True):
            dst[c_i, :, : arr.shape[1]] = arr
    d_sp = np.stack([resp[c][3] for c in cls])  # (n_sp, n): a carrier's trigger probability
    nu_sp = np.stack([resp[c][4] for c in cls])
    # the cascades: P (I - D_u P)^-1 for every step, the source's own echo left out
    eye = np.eye(n_sp)
    a_t = (eye[None] - d_sp.T[:, :, None] * p_in[None]).transpose(0, 2, 1)
    p_eff = np.linalg.solve(a_t, np.broadcast_to(p_in.T, (n, n_sp, n_sp))).transpose(0, 2, 1)
    p_eff[:, np.arange(n_sp), np.arange(n_sp)] = 0.0
    a_src, b_tgt = np.nonzero(np.any(p_eff > 0.0, axis=0))
    w = np.ascontiguousarray(p_eff[:, a_src, b_tgt].T)
    delay = sol.crosstalk_delay_s / sol.dt_s
    mx = _sst_cov.response_pairs_cov(
        s, n, first, band, taper, cls[a_src], cls[b_tgt], w, kav, kb, g_r, delay, n_lag
    )
    # siblings: the source kernel is G_c (no avalanche of c's own: kav only its own step)
    w_sib = np.einsum("au,ac,ab->cbu", nu_sp, p_in, p_in)
    w_sib[np.arange(n_sp), np.arange(n_sp)] = 0.0
    c_sib, b_sib = np.nonzero(np.any(w_sib > 0.0, axis=2))
    if c_sib.size:
        g_own = np.zeros_like(kav)
        steps = np.floor(s).astype(np.int64)
        g_own[:, np.arange(ns), 0] = g_r[:, steps, np.arange(ns) - first[steps]]
        # the pairs come in both orders and M + M^T counts each twice: half the weight
        w2 = np.ascontiguousarray(0.5 * w_sib[c_sib, b_sib])
        mx += _sst_cov.response_pairs_cov(
            s, n, first, band, taper, cls[c_sib], cls[b_sib], w2, g_own, g_r, g_r, delay,
            n_lag,
        )  # fmt: skip
    return mx


PAIRS_BAND_STEPS = 28
"""Chain steps beyond the output-high time over which the crosstalk responses
(``crosstalk="response"``) are followed, the last third tapered (``_sst_cov._taper``).
Their sharp parts are a pulse's two ends; what follows (the recharge, the relaxation to
the unconditional state, cycles long at 10 klux) is smooth and the differenced histogram
does not see it: on the 200 replicas of ``benchmarks/null_pvalues.py`` the null chi2/dof
is the same to 1e-4 with 28 and with 166 steps (Table II, bright return and 10 klux;
the covariance 40 % cheaper)."""


def periodic_interp_levels(sol: MacroPixelSolution, times_s: np.ndarray) -> np.ndarray:
    """(n_spad, n_times): each SPAD's probability of being high (the mean model's level)."""
    from expected.macro_pixel import periodic_interp

    return periodic_interp(sol.high, sol.dt_s, times_s)


def _saturation_probability(prob: np.ndarray, max_level: int) -> np.ndarray:
    """(n_samples,) P(S > max_level), S Poisson-binomial in ``prob[:, k]``."""
    n = prob.shape[0]
    if max_level >= n:
        return np.zeros(prob.shape[1])
    out = np.empty(prob.shape[1])
    dist = np.empty(n + 1)
    for k in range(prob.shape[1]):
        _kernels.poisson_binomial(np.ascontiguousarray(prob[:, k]), dist)
        out[k] = dist[max_level + 1 :].sum()
    return out


def _saturate(
    c_lag: np.ndarray, p11: np.ndarray, marg: np.ndarray, sat: np.ndarray, max_level: int
) -> None:
    """Replace, in place, the covariances of the pairs that involve a saturating sample by
    those of ``min(S, L)`` (bivariate Poisson-binomial; ``p11`` (n_spad, n_lag+1, ns, ns))."""
    n_lag1, ns = c_lag.shape[0], c_lag.shape[1]
    rows = np.flatnonzero(sat)
    for c in range(n_lag1):
        for a in rows:
            for b in range(ns):
                for x, y in ((a, b), (b, a)):
                    if c == 0 and x > y and sat[y]:
                        continue
                    v = _sst_cov.saturated_pair_cov(
                        np.ascontiguousarray(marg[:, x]),
                        np.ascontiguousarray(marg[:, y]),
                        np.ascontiguousarray(p11[:, c, x, y]),
                        max_level,
                    )
                    c_lag[c, x, y] = v
                    if c == 0:
                        c_lag[c, y, x] = v


def whitening(cov: np.ndarray) -> np.ndarray:
    r"""``W`` with :math:`W C W^T = I` (the inverse of the Cholesky factor of ``cov``): ``W r``
    turns residuals with covariance ``cov`` into independent unit-variance ones, so a fit
    can minimise :math:`|W (x - \mu)|^2` as a least-squares problem."""
    c = np.asarray(cov, dtype=np.float64)
    lo = linalg.cholesky(c + 1e-12 * np.trace(c) / max(c.shape[0], 1) * np.eye(c.shape[0]),
                         lower=True)  # fmt: skip
    return linalg.solve_triangular(lo, np.eye(c.shape[0]), lower=True)


@dataclass(frozen=True)
class GofResult:
    """Generalised chi-square test.

    Attributes
    ----------
    chi2 : float
    dof : int
    p_value : float
        :math:`P(\\chi^2_{dof} \\ge \\chi^2)`.
    """

    chi2: float
    dof: int
    p_value: float


def merge_matrix(weight: np.ndarray, minimum: float) -> np.ndarray:
    """(n_groups, n_bins) 0/1 matrix that sums runs of adjacent bins until each run's
    ``weight`` (expected counts, or variances) reaches ``minimum`` (the last run takes
    what is left). Merged bins keep the Gaussian limit of :func:`chi2_test` valid where
    single bins hold a few counts."""
    w = np.asarray(weight, dtype=np.float64)
    group = np.empty(w.size, np.int64)
    g, acc = 0, 0.0
    for k, v in enumerate(w):
        group[k] = g
        acc += v
        if acc >= minimum:
            g, acc = g + 1, 0.0
    if acc < minimum and g > 0:
        group[group == g] = g - 1
    n_groups = int(group.max()) + 1 if w.size else 0
    m = np.zeros((n_groups, w.size))
    m[group, np.arange(w.size)] = 1.0
    return m


def chi2_test(
    observed: np.ndarray,
    expected: np.ndarray,
    cov: np.ndarray,
    *,
    min_variance: float = 25.0,
    drop_last: bool = False,
) -> GofResult:
    """:math:`r^T C^{-1} r` with ``r = A (observed - expected)`` and ``C -> A C A^T``.

    ``A`` = :func:`merge_matrix` of the variances with ``min_variance``
    (Gaussian limit); bins with zero variance are left out; ``drop_last``
    removes one more (a multinomial covariance is singular when the bins hold
    every cycle).
    """
    a = merge_matrix(np.diag(cov), min_variance)
    cov = a @ cov @ a.T
    r = a @ (np.asarray(observed, dtype=np.float64) - np.asarray(expected, dtype=np.float64))
    keep = np.flatnonzero(np.diag(cov) > 0.0)
    if drop_last and keep.size:
        keep = keep[:-1]
    c = cov[np.ix_(keep, keep)]
    cf = linalg.cho_factor(c + 1e-12 * np.trace(c) / max(keep.size, 1) * np.eye(keep.size))
    chi2 = float(r[keep] @ linalg.cho_solve(cf, r[keep]))
    return GofResult(chi2, int(keep.size), float(stats.chi2.sf(chi2, keep.size)))


def architecture_gof(
    name: str,
    observed: np.ndarray,
    expected_per_cycle: np.ndarray,
    n_cycles: int,
    sol: MacroPixelSolution,
    tdc: TdcParams,
    grid: BinGrid,
) -> GofResult:
    """The chi-square test of one architecture's histogram with its own noise model.

    ``first_photon`` and ``coincidence`` with one conversion per cycle: multinomial;
    ``sst`` level: on :func:`sst_difference` with :func:`sst_difference_covariance`;
    the others (and SST edge mode): Poisson.
    """
    mu = n_cycles * np.asarray(expected_per_cycle, dtype=np.float64)
    obs = np.asarray(observed, dtype=np.float64)
    one_per_cycle = name == "coincidence" and CoincidenceParams.from_tdc(tdc).conversions == 1
    if name == "first_photon" or one_per_cycle:
        return chi2_test(obs, mu, multinomial_covariance(expected_per_cycle, n_cycles))
    if name == "sst" and SstParams.from_tdc(tdc).mode == "level":
        cov = sst_difference_covariance(sol, tdc, grid, n_cycles)
        return chi2_test(sst_difference(obs), sst_difference(mu), cov)
    return chi2_test(obs, mu, poisson_covariance(expected_per_cycle, n_cycles))
