"""numba kernels of the expected-histogram model (private; see ``expected.spad_chain``).

The per-SPAD Markov chain in "time since the last avalanche" (the age) on a
uniform grid of step ``dt``, advanced one laser cycle at a time; the
periodic steady state is the fixed point of that one-cycle map. Everything is
``@njit(cache=True, nogil=True)`` (callers may run several macro-pixels on threads, as
``spadscan.calibrate`` does over runs) and works on arrays and scalars only.

State of one SPAD at a grid instant (probability masses that sum to 1):
``u[j]``, age in ``[j dt, (j+1) dt)``; ``tail[0]``, age >= ``n_cells dt``
(armed, output low); ``tail[1]`` the mean of ``exp(-age / tau_r)`` of the
tail (passive only) and ``tail[2 + c]`` the mean of ``exp(-age / tau_c)``
(trap class ``c``).

Tables per cell ``j`` (``expected.spad_chain.ChainTables``): ``cl[j] = 1 -
gl[j]`` with ``gl[j]`` the step-averaged relative trigger probability ``g``;
``ea[j]`` the probability that no trap release triggers in the step;
``ef[j]`` the share of the cell's avalanches that are output rising edges;
``hf[j]`` the share of the cell that is output-high at the instant.

Speed: the survival of a cell over a step is ``exp(-r gl) = exp(-r) exp(r cl)``;
for ``r < 0.05`` (every background step) ``exp(r cl)`` is its Taylor
polynomial of degree 6 (error below ``0.05**7 / 7! = 1.6e-13``; degree 4 below
``r = 1e-3``, error below 8e-18), so the cell loop has no transcendental function
and vectorises; the survivals are recomputed only when ``r`` changes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "advance_cycle",
    "coincidence_rate",
    "multi_event_rate",
    "poisson_binomial",
    "saturated_sum_moments",
    "stationary_state",
    "steady_state",
    "steady_state_traps",
]

_SMALL = 0.05
_TINY = 1e-3


@njit(cache=True, nogil=True, inline="always")
def _put(dst, lo, src):  # pragma: no cover - numba
    """``dst[lo:lo + len(src)] = src`` as an element loop (a slice assigned from an array
    makes numba compile its shape-mismatch message, ~3.6 CPU-s once per process)."""
    for j in range(src.shape[0]):
        dst[lo + j] = src[j]


@njit(cache=True, nogil=True, inline="always")
def _take(dst, src, lo):  # pragma: no cover - numba
    """``dst[:] = src[lo:lo + len(dst)]`` as an element loop (:func:`_put`)."""
    for j in range(dst.shape[0]):
        dst[j] = src[lo + j]


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _cell_survivals(r, cl, ea, surv):  # pragma: no cover - numba
    """Each cell's survival over a step of ``r`` carriers, ``exp(-r (1 - cl_j)) ea_j``, into
    ``surv`` (``exp(r cl)`` as a Taylor polynomial below ``_SMALL``: :func:`advance_cycle`)."""
    n_c = cl.shape[0]
    if r < _TINY:
        er = math.exp(-r)
        for j in range(n_c):
            y = r * cl[j]
            p = 1.0 + y * (1.0 + y * (0.5 + y * (1.0 / 6.0 + y * (1.0 / 24.0))))
            surv[j] = er * p * ea[j]
    elif r < _SMALL:
        er = math.exp(-r)
        for j in range(n_c):
            y = r * cl[j]
            p = 1.0 + y * (1.0 + y * (0.5 + y * (1.0 / 6.0 + y * (1.0 / 24.0 + y * (
                1.0 / 120.0 + y * (1.0 / 720.0))))))  # fmt: skip
            surv[j] = er * p * ea[j]
    else:
        for j in range(n_c):
            surv[j] = math.exp(-r * (1.0 - cl[j])) * ea[j]


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _tail_avalanches(r, tail, tail_kappa, ap_rate):  # pragma: no cover - numba
    """The avalanches of the ready tail in a step, ``tail[0] (1 - exp(-h))``, ``h`` its
    hazard from ``r`` carriers and the pending traps' releases."""
    g_t = 1.0 - tail[1] * tail_kappa
    h_t = r * g_t
    for c in range(ap_rate.shape[0]):
        h_t += g_t * ap_rate[c] * tail[2 + c]
    if h_t < _TINY:
        # -expm1(-h) to degree 5 (error below 1e-3**6 / 6! = 1.4e-21)
        return tail[0] * (h_t * (1.0 - h_t * (0.5 - h_t * (1.0 / 6.0 - h_t * (
            1.0 / 24.0 - h_t * (1.0 / 120.0))))))  # fmt: skip
    return tail[0] * -math.expm1(-h_t)


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _tail_join(tail, in_t, tail_cin, tail_rho, ap_cin, ap_rho):  # pragma: no cover - numba
    """The oldest cell's mass ``in_t`` joins the tail (its carrier and trap weights averaged
    by mass), then the weights decay one step."""
    n_tr = ap_cin.shape[0]
    tot = tail[0] + in_t
    if tot > 0.0:
        tail[1] = (tail[0] * tail[1] + in_t * tail_cin) / tot
        for c in range(n_tr):
            tail[2 + c] = (tail[0] * tail[2 + c] + in_t * ap_cin[c]) / tot
    tail[0] = tot
    tail[1] *= tail_rho
    for c in range(n_tr):
        tail[2 + c] *= ap_rho[c]


@njit(cache=True, nogil=True, fastmath=True)
def advance_cycle(
    rk, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, paralyzable,
    absorb, u, tail, out_av, out_edge, out_high, out_mass,
):  # pragma: no cover - numba  # fmt: skip
    """Advance the chain of one SPAD through the ``rk.shape[0]`` steps of one cycle, in place.

    ``rk[k]`` is the expected number of triggering carriers (at full bias) in
    step ``k``. Per step ``k`` it writes ``out_av[k]`` (avalanche
    probability), ``out_edge[k]`` (output rising-edge probability),
    ``out_high[k]`` (probability that the output is high at the step's start)
    and ``out_mass[k]`` (total mass at the step's start: 1, or in ``absorb``
    mode the probability of no edge so far). ``absorb``: edges leave the chain
    (first-passage survival) instead of restarting it; re-triggers and
    restarts stay.

    The cells' survivals over a step depend on the step only through ``rk[k]``: they
    are recomputed only when it changes (a constant background repeats them), and
    ``exp(r cl)`` is a Taylor polynomial of degree 4 below ``r = 1e-3`` (error below
    ``1e-3**5 / 5! = 8e-18``), of degree 6 below 0.05. The cells move one age on
    into the other of two buffers (swapped: no copy, no loop-carried dependence).
    """
    n_c = u.shape[0]
    surv = np.empty(n_c)
    cur = np.empty(n_c + 1)
    nxt = np.empty(n_c + 1)
    _put(cur, 0, u)
    r_prev = -1.0  # carriers are >= 0: the first step computes the survivals
    for k in range(rk.shape[0]):
        r = rk[k]
        if r != r_prev:
            r_prev = r
            _cell_survivals(r, cl, ea, surv)
        a_t = _tail_avalanches(r, tail, tail_kappa, ap_rate)
        # the cells: observables at the start of the step, then every cell moves one age on
        high = 0.0
        av = a_t
        edge = a_t
        for j in range(n_c):
            m = cur[j]
            s = m * surv[j]
            a = m - s
            high += m * hf[j]
            av += a
            edge += a * ef[j]
            nxt[j + 1] = s
        if absorb:
            mass = tail[0]
            for j in range(n_c):
                mass += cur[j]
            out_mass[k] = mass
        else:
            out_mass[k] = 1.0
        in_t = nxt[n_c]
        tail[0] -= a_t
        out_high[k] = high
        _tail_join(tail, in_t, tail_cin, tail_rho, ap_cin, ap_rho)
        # every avalanche restarts the age (paralyzable: every arrival, edge or restart)
        nxt[0] = (av - edge) if absorb else av
        out_av[k] = av
        out_edge[k] = edge
        cur, nxt = nxt, cur
    _take(u, cur, 0)


@njit(cache=True, nogil=True)
def _extrapolate_state(u, tail, d, f):  # pragma: no cover - numba
    """Aitken's step of :func:`steady_state`: the state ``(u, tail)`` moved by ``f d`` (``d``
    the last cycle's change, cells then tail), clipped at 0 and renormalised to mass 1 (the
    cycle map keeps the mass of ``u`` and ``tail[0]``, ``tail[1:]`` being means over the
    tail: what the clipping added no later cycle would remove)."""
    n_c = u.shape[0]
    for j in range(n_c):
        u[j] = max(u[j] + f * d[j], 0.0)
    for j in range(tail.shape[0]):
        tail[j] = max(tail[j] + f * d[n_c + j], 0.0)
    tot = tail[0]
    for j in range(n_c):
        tot += u[j]
    for j in range(n_c):
        u[j] /= tot
    tail[0] /= tot


@njit(cache=True, nogil=True)
def steady_state(
    rk, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, paralyzable,
    tol, max_cycles, u, tail, out_av, out_edge, out_high, out_mass,
):  # pragma: no cover - numba  # fmt: skip
    """Iterate :func:`advance_cycle` from the given state to the periodic steady state.

    Stops when no state entry changes by more than ``tol`` over a cycle (or
    after ``max_cycles``); the outputs are those of the last cycle, whose
    start state is the fixed point to within ``tol``. Returns the cycles run.

    Acceleration: the one-cycle map is linear, and after a cycle or two its
    error decays geometrically with the second eigenvalue ``lambda``; when two
    consecutive changes are close to parallel, the state is moved to the
    limit of the geometric series, ``x + d lambda / (1 - lambda)`` (Aitken's
    delta-squared on the dominant mode), and the next cycle checks it; the state is
    then renormalised to mass 1 (an extrapolated entry clipped at 0 adds mass).
    """
    n_c = u.shape[0]
    n_s = n_c + tail.shape[0]
    x = np.empty(n_s)
    prev = np.empty(n_s)
    d_old = np.zeros(n_s)
    have_old = False
    for it in range(max_cycles):
        _put(prev, 0, u)
        _put(prev, n_c, tail)
        advance_cycle(rk, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho,
                      tail_cin, paralyzable, False, u, tail, out_av, out_edge, out_high,
                      out_mass)  # fmt: skip
        _put(x, 0, u)
        _put(x, n_c, tail)
        d = 0.0
        for j in range(n_c + 1):
            d = max(d, abs(x[j] - prev[j]))
        if d <= tol:
            return it + 1
        num = 0.0
        den = 0.0
        for j in range(n_s):
            dn = x[j] - prev[j]
            num += dn * d_old[j]
            den += d_old[j] * d_old[j]
            d_old[j] = dn
        if have_old and den > 0.0:
            lam = num / den
            if 0.0 < lam < 0.9:
                _extrapolate_state(u, tail, d_old, lam / (1.0 - lam))
                have_old = False
                continue
        have_old = True
    return max_cycles


@njit(cache=True, nogil=True)
def poisson_binomial(p, out):  # pragma: no cover - numba
    """Distribution of the number of successes of independent Bernoulli(p_i), into ``out``.

    ``out`` (n + 1,): ``out[m] = P(sum = m)``, by the standard O(n^2) recursion
    (e.g. Y. Hong, Comput. Stat. Data Anal. 59, 41 (2013), the "direct convolution").
    """
    n = p.shape[0]
    out[:] = 0.0
    out[0] = 1.0
    for i in range(n):
        q = p[i]
        for m in range(i + 1, 0, -1):
            out[m] = out[m] * (1.0 - q) + out[m - 1] * q
        out[0] *= 1.0 - q


@njit(cache=True, nogil=True)
def saturated_sum_moments(p, max_level):  # pragma: no cover - numba
    """Mean and variance of ``min(sum_i X_i, max_level)``, X_i ~ Bernoulli(p[s, i]) per sample.

    ``p`` (n_samples, n): one row of probabilities per sample. Returns (mean, var), (n_samples,).
    """
    ns, n = p.shape
    mean = np.empty(ns)
    var = np.empty(ns)
    dist = np.empty(n + 1)
    for s in range(ns):
        poisson_binomial(p[s], dist)
        m1 = 0.0
        m2 = 0.0
        for m in range(n + 1):
            v = min(m, max_level)
            m1 += v * dist[m]
            m2 += v * v * dist[m]
        mean[s] = m1
        var[s] = max(m2 - m1 * m1, 0.0)
    return mean, var


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _step_pair_factors(bb, p_one, k, n_lags, x, y):  # pragma: no cover - numba
    """``x[m, i]``, ``y[m, i]``: the pair factors of :func:`multi_event_rate` between
    steps ``u = k - m`` and ``t = k`` (periodic), ``m = 1 .. n_lags - 1``, for one step
    ``k``: ``rho_ij(u, t) = x[m, i] * y[m, j]`` for ``i != j``. With ``r_k = 1 / (1 -
    b_k(u) - b_k(t))``: ``x_i = Q (1 - b_i(t)) r_i``, ``y_j = (1 - b_j(u)) r_j``, ``Q =
    prod_k q_k = prod_k (1 - b_k(u) - b_k(t)) / (P(u) P(t))``, ``P = prod_k (1 - b_k)``
    (``p_one``); ``bb`` (n_steps, n). Per step, not as a table over all steps: the
    table (2 x 1.6 MB at 16 SPADs, 334 steps, 38 lags) cost more in page faults of
    its fresh memory than the arithmetic."""
    ns, n = bb.shape
    for m in range(1, n_lags):
        u = (k - m) % ns
        p_ut = 1.0
        for j in range(n):
            f = max(1.0 - bb[u, j] - bb[k, j], 1e-300)
            p_ut *= f
            y[m, j] = 1.0 / f
        big_q = p_ut / (p_one[u] * p_one[k])
        for j in range(n):
            r = y[m, j]
            x[m, j] = big_q * (1.0 - bb[k, j]) * r
            y[m, j] = (1.0 - bb[u, j]) * r


@njit(cache=True, nogil=True, fastmath=True)
def multi_event_rate(edge, block, moments, window_steps, lag_weight):  # pragma: no cover - numba
    r"""Expected conversions per step of the multi-event converter (periodic): the OR
    stream's pair correlation, and the converter's freeness conditioned on the edge.

    ``edge`` (n, n_steps): rising-edge probability of each SPAD per step; ``block``
    (n, n_steps): expected edges of each SPAD in the OR pulse width ``w`` before the
    step's middle; ``moments`` (3, m): ``span = moments[0]``, the share of step ``k -
    m`` inside ``(t - d, t - w)`` averaged over the edge's place in step ``k`` (``d``
    the converter dead time), and its first moments (``architectures.
    dead_span_moments``): the share of lag ``m`` in the second sweep is ``span[m] +
    a_i moments[1, m] + moments[2, m] r(k - m)``, ``a_i`` the relative slope of
    ``o_i`` at step ``k`` and ``r`` that of the conversions at the earlier step
    (central differences; second order in the step); only steps ``k <
    window_steps`` convert; ``lag_weight[m]``: how far the pair
    factors hold at a lag of ``m`` steps (1 while ``m dt + w`` is within the SPADs'
    dead time ``t_d``, 0 beyond, linear across one step); it must reach the first lag
    where it is 0, or its end is taken as that lag.

    Exact: an edge of SPAD ``i`` is an OR rising edge when no other SPAD had an edge
    in the OR width before it (at most one each), at rate
    :math:`o_i(t) = e_i(t) \prod_{k \ne i} (1 - b_k(t))`; at most one conversion fits
    in ``d`` and none in ``(t - w, t)`` before an OR rising edge, so

    .. math:: c_i(t) = o_i(t)\,[1 - D_i(t)], \qquad
              D_i(t) = \sum_{j} \int_{t-d}^{t-w}
              \rho_{ij}(u, t)\, c_j(u)\, \Phi_i(u; t)\, du,

    :math:`o_i(t)\rho_{ij}(u,t)` the rate of ``i``'s OR edges at ``t`` given an OR
    rising edge of ``j`` at ``u``, :math:`\Phi_i(u; t)` how much likelier the
    converter was free for an OR edge at ``u`` given ``i``'s OR edge at ``t``.
    First order (Knoll ch. 4, the OR stream as Poisson): :math:`\rho = \Phi = 1`.

    *Pair factor*, exact for independent SPADs whose edges are at least ``t - u + w``
    apart (each has at most one edge in ``(u - w, t)``): with
    :math:`q_k = (1 - b_k(u) - b_k(t)) / [(1 - b_k(u)) (1 - b_k(t))]`

    .. math:: \rho_{ij}(u,t) = \frac{\prod_{k \ne i,j} q_k}{(1 - b_i(u))(1 - b_j(t))}
              \ (i \ne j), \qquad \rho_{ii} = 0:

    the converting SPAD is dead through the converter's dead time (the rate of later
    edges is the other SPADs'), a SPAD silent in one OR width cannot fire in the
    other, and one firing in one is silent in the other.

    *Freeness factor*: the converter's own recursion run in the system conditioned on
    ``i``'s edge at ``t`` (SPAD ``i`` silent before it, the others' rates times their
    pair factors to it), relative to the unconditioned one, lag by lag back to where
    the pair factors end:

    .. math:: \Phi_i(s; t) = \frac{1 - \sum_l \int_{s-d}^{s-w}
              c_l(v)\,\rho_{il}(v,t)\,\Phi_i(v; t)\,dv}
              {1 - \sum_l \int_{s-d}^{s-w} c_l(v)\,dv},

    a closure (the conditionings on an OR edge at ``s`` and on ``i``'s at ``t`` taken
    to change the freeness at ``s`` independently). Exact in two limits: a
    stationary Poisson OR stream (:math:`\Phi_i = F_{-i} / F`, the freeness of the
    non-paralyzable converter without SPAD ``i`` over that with it, :math:`F = 1 /
    (1 + R d)`), and a converter free for certain at ``v`` (the first conversion of a
    pulse: :math:`\Phi_i = 1`, the pair term exact). It replaces s22's triplet
    closure (the pair factors of three edges, Kirkwood's superposition), which had
    the converter's freeness at the earlier conversion unconditioned on ``i``, so
    that ``i``'s exclusion and the pair factors were not carried to the deeper
    conversions (overstating them by :math:`1 / F` for a Poisson stream: 100 klux
    totals 0.24 % low, 0.035 % error; an OR width of 0 9.8 % low).

    This is the dead-time filter of a superposition of renewal processes (Cox and
    Smith, Biometrika 41, 91 (1954); Muller, NIM 112, 47 (1973)) with the pair
    correlation and the freeness taken through the converter's recursion. A factor at
    a lag beyond ``t_d`` falls back to first order (``lag_weight``), so that the model
    is continuous in ``t_d``. The own step's share ``span[0]`` (``w`` below a step) is
    solved implicitly with :math:`\rho_{ij} = 1`. Two passes carry the dead time
    across the cycle's end; the first (:math:`\Phi = 1`) gives the window's last
    steps that the second's first steps see.

    Memory: the pair factors are computed per step for its lags
    (:func:`_step_pair_factors`), the SPADs the inner index (fresh tables over the
    whole cycle cost more in page faults than the arithmetic).
    """
    n, ns = edge.shape
    bb = np.empty((ns, n))
    for k in range(ns):
        for j in range(n):
            bb[k, j] = min(block[j, k], 1.0 - 1e-9)
    span = moments[0]
    span1 = moments[1]
    kap = moments[2]
    n_span = span.shape[0]
    m0 = n_span  # the first lag with a share of the dead time
    for m in range(n_span - 1, 0, -1):
        if span[m] > 0.0:
            m0 = m
    n_w = 1  # lags 1 .. n_w - 1 carry pair factors (lag_weight > 0)
    for m in range(1, lag_weight.shape[0]):
        if lag_weight[m] > 0.0:
            n_w = m + 1
    n_x = max(n_w, n_span)
    n_q = n_w + n_span  # lags whose conversions the freeness recursion reads
    x = np.zeros((n_x, n))
    y = np.zeros((n_x, n))
    p_one = np.empty(ns)
    o = np.empty((ns, n))
    for k in range(ns):
        prod = 1.0
        for j in range(n):
            prod *= 1.0 - bb[k, j]
        p_one[k] = prod
        for i in range(n):
            o[k, i] = edge[i, k] * prod / (1.0 - bb[k, i])
    c = np.zeros((ns, n))
    pq = np.zeros((n_q, n))  # conversions at lag m given i's edge, over Phi_i(m)
    qq = np.zeros((n_q, n))  # pq * Phi
    sq = np.zeros((n_q + 1, n))  # suffix sums of qq over the lags
    cs = np.zeros(n_q + 1)
    # the dead time's run of whole steps (shares exactly 1, summed from sq) and the
    # other lags with a share (each weighted)
    a1 = 1
    a2 = 0
    a = 1
    while a < n_span:
        if span[a] == 1.0:
            b = a
            while b + 1 < n_span and span[b + 1] == 1.0:
                b += 1
            if b - a > a2 - a1:
                a1 = a
                a2 = b
            a = b + 1
        else:
            a += 1
    special = np.zeros(n_span, np.int64)
    n_sp = 0
    for a in range(1, n_span):
        if span[a] != 0.0 and not (a1 <= a <= a2):
            special[n_sp] = a
            n_sp += 1
    acc = np.zeros(n)
    d_i = np.zeros(n)
    s0 = span[0]
    for sweep in range(2):
        full = sweep == 1
        for k in range(ns):
            if k >= window_steps:
                c[k, :] = 0.0
                continue
            _step_pair_factors(bb, p_one, k, n_x if full else n_span, x, y)
            d_i[:] = 0.0
            if full:
                seen = 0.0
                for m in range(max(m0 - 1, 1), n_q):  # the lags D and Phi read
                    u = (k - m) % ns
                    cc = 0.0
                    for j in range(n):
                        cc += c[u, j]
                    cs[m] = cc
                    seen += cc
                    if m < n_w:
                        wp = lag_weight[m]
                        tot = 0.0
                        for j in range(n):
                            tot += c[u, j] * y[m, j]
                        for i in range(n):
                            rho = x[m, i] * (tot - c[u, i] * y[m, i])
                            pq[m, i] = wp * rho + (1.0 - wp) * cc
                    else:
                        for i in range(n):
                            pq[m, i] = cc
                    for i in range(n):
                        qq[m, i] = pq[m, i]  # Phi = 1 where the factors do not hold
                if seen > 0.0 and n_w > m0:
                    # Phi_i(m) from the deepest lag with pair factors to the shallowest;
                    # the window's run of whole steps from suffix sums of qq
                    sq[n_q, :] = 0.0
                    for m in range(n_q - 1, n_w - 1, -1):
                        for i in range(n):
                            sq[m, i] = sq[m + 1, i] + qq[m, i]
                    for m in range(n_w - 1, m0 - 1, -1):
                        g = 1.0
                        for a in range(n_span):
                            g -= span[a] * cs[m + a]
                        for i in range(n):
                            acc[i] = 1.0 - (sq[m + a1, i] - sq[m + a2 + 1, i])
                        for q in range(n_sp):
                            a = special[q]
                            sa = span[a]
                            for i in range(n):
                                acc[i] -= sa * qq[m + a, i]
                        for i in range(n):
                            phi = acc[i] / max(g + s0 * pq[m, i], 1e-12)
                            qq[m, i] = pq[m, i] * phi
                            sq[m, i] = sq[m + 1, i] + qq[m, i]
                # second order in the step: the edge's and the conversions' slopes
                for i in range(n):
                    ok = o[k, i]
                    acc[i] = 0.0
                    if ok > 0.0:
                        acc[i] = (o[(k + 1) % ns, i] - o[(k - 1) % ns, i]) / (2.0 * ok)
                for m in range(m0, n_span):
                    s = span[m]
                    s1 = span1[m]
                    sk = 0.0
                    if cs[m] > 0.0:
                        up = cs[m - 1] if m > 1 else cs[m]
                        sk = kap[m] * (up - cs[m + 1]) / ((2.0 if m > 1 else 1.0) * cs[m])
                    for i in range(n):
                        d_i[i] += (s + s1 * acc[i] + sk) * qq[m, i]
            else:
                for m in range(1, n_span):
                    s = span[m]
                    if s == 0.0:
                        continue
                    u = (k - m) % ns
                    wp = lag_weight[m] if m < lag_weight.shape[0] else 0.0
                    tot = 0.0
                    plain = 0.0
                    for j in range(n):
                        tot += c[u, j] * y[m, j]
                        plain += c[u, j]
                    if plain == 0.0:
                        continue
                    for i in range(n):
                        rho = x[m, i] * (tot - c[u, i] * y[m, i])
                        d_i[i] += s * (wp * rho + (1.0 - wp) * plain)
            num = 0.0
            den = 1.0
            for i in range(n):
                r = o[k, i] / (1.0 - s0 * o[k, i])
                num += r * max(1.0 - d_i[i], 0.0)
                den += s0 * r
            big_c = num / den
            for i in range(n):
                c[k, i] = o[k, i] * max(1.0 - d_i[i] - s0 * big_c, 0.0) / (1.0 - s0 * o[k, i])
    out = np.zeros(ns)
    for k in range(ns):
        t = 0.0
        for i in range(n):
            t += c[k, i]
        out[k] = t
    return out


@njit(cache=True, nogil=True)
def coincidence_rate(edge, open_prob, k_need):  # pragma: no cover - numba
    """Expected comparator rising edges per step of the k-of-n coincidence detector.

    ``edge`` (n, n_steps): rising-edge probability of each SPAD per step;
    ``open_prob`` (n, n_steps): probability that SPAD ``j`` has an open window
    (an edge within the coincidence window before the step's middle). The
    comparator rises on an edge of SPAD ``i`` when exactly ``k - 1`` other
    SPADs have an open window: Poisson-binomial of the others (exact for
    independent SPADs whose dead time is at least the window, so that each
    holds at most one window open). Also returns the probability that the
    comparator is low (fewer than ``k`` windows open) at each step's middle.
    """
    n, ns = edge.shape
    out = np.zeros(ns)
    low = np.zeros(ns)
    dist = np.empty(n + 1)
    sub = np.empty(n + 1)
    q = np.empty(n)
    for k in range(ns):
        for j in range(n):
            q[j] = open_prob[j, k]
        poisson_binomial(q, dist)
        pl = 0.0
        for m in range(k_need):
            pl += dist[m]
        low[k] = pl
        s = 0.0
        for i in range(n):
            e = edge[i, k]
            if e <= 0.0:
                continue
            qi = q[i]
            if qi <= 0.5:
                # remove SPAD i: P_-i(m) = (P(m) - qi P_-i(m-1)) / (1 - qi)
                prev = 0.0
                for m in range(k_need):
                    prev = (dist[m] - qi * prev) / (1.0 - qi)
                    sub[m] = prev
            else:
                # from the top: P_-i(m-1) = (P(m) - (1-qi) P_-i(m)) / qi
                nxt = 0.0
                for m in range(n, 0, -1):
                    nxt = (dist[m] - (1.0 - qi) * nxt) / qi
                    sub[m - 1] = nxt
            s += e * max(sub[k_need - 1], 0.0)
        out[k] = s
    return out, low


@njit(cache=True, nogil=True)
def stationary_state(
    gl, ea, rate, tail_kappa, tail_rho, tail_cin, ap_rate, ap_rho, ap_cin
):  # pragma: no cover - numba
    """Stationary (cells, tail) under ``rate`` carriers per step (``spad_chain.initial_state``).

    The tail is the chain's own closure at its fixed point: it fires with
    ``a = 1 - exp(-(r g + g sum_c P_c t_c))``, ``g = 1 - c kappa``, where its means
    ``c = rho a c_in / (1 - rho (1 - a))`` (and ``t_c`` likewise) depend on ``a``: a few
    fixed-point iterations (they contract by ~``rho (1 - a)`` x ``r kappa``).
    """
    n_c = gl.shape[0]
    n_tr = ap_rho.shape[0]
    u = np.empty(n_c)
    tail = np.zeros(2 + n_tr)
    acc = 1.0
    for j in range(n_c):
        u[j] = acc
        acc *= math.exp(-rate * gl[j]) * ea[j]
    a = -math.expm1(-rate * (1.0 - tail_cin * tail_kappa))
    for _ in range(8):
        cbar = tail_rho * a * tail_cin / max(1.0 - tail_rho * (1.0 - a), 1e-300)
        g_t = 1.0 - cbar * tail_kappa
        h_t = rate * g_t
        for c in range(n_tr):
            t_c = ap_rho[c] * a * ap_cin[c] / max(1.0 - ap_rho[c] * (1.0 - a), 1e-300)
            h_t += g_t * ap_rate[c] * t_c
        a = -math.expm1(-h_t)
    tail[0] = acc / max(a, 1e-300)
    tail[1] = tail_rho * a * tail_cin / max(1.0 - tail_rho * (1.0 - a), 1e-300)
    for c in range(n_tr):
        tail[2 + c] = ap_rho[c] * a * ap_cin[c] / max(1.0 - ap_rho[c] * (1.0 - a), 1e-300)
    norm = tail[0]
    for j in range(n_c):
        norm += u[j]
    for j in range(n_c):
        u[j] /= norm
    tail[0] /= norm
    return u, tail


@njit(cache=True, nogil=True)
def solve_rows(
    rows, cl, ea, ef, hf, gl, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin,
    paralyzable, tol, max_cycles, use_start, u_start, t_start, last_start,
    u, tail, out_av, out_edge, out_high, out_mass, cycles,
):  # pragma: no cover - numba  # fmt: skip
    """:func:`steady_state` of every row of ``rows`` (m, n) in one call (``macro_pixel``).

    Start: the stationary state under the row's last carriers, or (``use_start``) the
    given state shifted by the change of the stationary state between ``last_start[r]``
    and the row's last carriers (``macro_pixel._solve_rows``). Writes the final states
    ``u`` (m, n_c), ``tail`` (m, n_t), the outputs (m, n) and the cycles run (m,).
    """
    m = rows.shape[0]
    n_c = gl.shape[0]
    for r in range(m):
        rk = rows[r]
        new_u, new_t = stationary_state(
            gl, ea, rk[-1], tail_kappa, tail_rho, tail_cin, ap_rate, ap_rho, ap_cin
        )
        if rk[-1] <= 0.0:
            new_u[:] = 0.0
            new_t[:] = 0.0
            new_t[0] = 1.0
        if use_start:
            old_u, old_t = stationary_state(
                gl, ea, last_start[r], tail_kappa, tail_rho, tail_cin, ap_rate, ap_rho, ap_cin
            )
            if last_start[r] <= 0.0:
                old_u[:] = 0.0
                old_t[:] = 0.0
                old_t[0] = 1.0
            for j in range(n_c):
                u[r, j] = max(u_start[r, j] + new_u[j] - old_u[j], 0.0)
            for j in range(tail.shape[1]):
                tail[r, j] = max(t_start[r, j] + new_t[j] - old_t[j], 0.0)
        else:
            _put(u[r], 0, new_u)
            _put(tail[r], 0, new_t)
        cycles[r] = steady_state(
            rk, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin,
            paralyzable, tol, max_cycles, u[r], tail[r], out_av[r], out_edge[r], out_high[r],
            out_mass[r],
        )  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _remove_one(dist, length, qi, out, upto):  # pragma: no cover - numba
    """Poisson-binomial ``dist[:length]`` without one Bernoulli(qi) member, into
    ``out[:length - 1]`` (forward for qi <= 0.5, only the first ``upto`` entries; from
    the top otherwise, all of them: both stable)."""
    top = length - 1
    if qi <= 0.5:
        inv = 1.0 / (1.0 - qi)
        prev = 0.0
        for m in range(min(top, upto)):
            prev = (dist[m] - qi * prev) * inv
            out[m] = prev
    else:
        inv = 1.0 / qi
        nxt = 0.0
        for m in range(top, 0, -1):
            nxt = (dist[m] - (1.0 - qi) * nxt) * inv
            out[m - 1] = nxt


@njit(cache=True, nogil=True)
def coincidence_crosstalk(pa, pb, y, z, open_prob, edge, k_need):  # pragma: no cover - numba
    r"""First-order crosstalk corrections to :func:`coincidence_rate` (rising edges, low).

    A pair (source ``a`` opens a window, its crosstalk fires ``b`` ``d`` later) is
    correlated: when ``b``'s edge comes, ``a``'s window is open for sure, where the
    independent model gave it its marginal :math:`q_a`. Per pair edge (``y``, per step)
    the rising-edge rate changes by :math:`(1-q_a)(P_{-ab}(k-2) - P_{-ab}(k-1))`, and
    the probability of fewer than ``k`` open windows by :math:`z\,(P_{-ab}(k-1) -
    P_{-ab}(k-2))`, with ``z`` the probability that both windows are open from one pair
    and :math:`P_{-ab}` the Poisson-binomial of the other SPADs' open windows. The
    edges of the other SPADs ``c`` meet the pair's two open windows more often, and one
    of them less often, than independent windows would give: their rate changes by
    :math:`e_c z\,(P(k-3) - 2P(k-2) + P(k-1))` (``P`` without ``a`` and ``b``; leaving
    ``c`` in it is of order its own open probability).
    """
    n, ns = open_prob.shape
    n_p = pa.shape[0]
    d_rate = np.zeros(ns)
    d_low = np.zeros(ns)
    # per step: the Poisson-binomial of all open windows, the removals' extent, all edges
    dist = np.empty((ns, n + 1))
    upto = np.empty(ns, np.int64)
    e_tot = np.zeros(ns)
    q = np.empty(n)
    for k in range(ns):
        qmax = 0.0
        for j in range(n):
            q[j] = open_prob[j, k]
            qmax = max(qmax, q[j])
            e_tot[k] += edge[j, k]
        poisson_binomial(q, dist[k])
        # partial forward removals suffice unless one goes from the top (q > 0.5)
        upto[k] = n + 1 if qmax > 0.5 else k_need + 1
    # the pairs come sorted by source: per source, its removal at every step, then its
    # pairs step by step (the same sums, in the same order per step, as pair by pair)
    s1 = np.empty((ns, n + 1))
    s2 = np.empty(n + 1)
    m0 = 0
    while m0 < n_p:
        a = pa[m0]
        m1 = m0
        while m1 < n_p and pa[m1] == a:
            m1 += 1
        for k in range(ns):
            _remove_one(dist[k], n + 1, open_prob[a, k], s1[k], upto[k])
        for m in range(m0, m1):
            b = pb[m]
            for k in range(ns):
                ym = y[m, k]
                zm = z[m, k]
                if ym <= 0.0 and zm <= 0.0:
                    continue
                _remove_one(s1[k], n, open_prob[b, k], s2, k_need)
                p_k1 = max(s2[k_need - 1], 0.0) if k_need - 1 <= n - 2 else 0.0
                p_k2 = max(s2[k_need - 2], 0.0) if k_need >= 2 else 0.0
                p_k3 = max(s2[k_need - 3], 0.0) if k_need >= 3 else 0.0
                others = e_tot[k] - edge[a, k] - edge[b, k]
                d_rate[k] += ym * (1.0 - open_prob[a, k]) * (p_k2 - p_k1)
                d_rate[k] += zm * others * (p_k3 - 2.0 * p_k2 + p_k1)
                d_low[k] += zm * (p_k1 - p_k2)
        m0 = m1
    return d_rate, d_low


@njit(cache=True, nogil=True)
def subtract_rows(out, rows, x):  # pragma: no cover - numba
    """``out[rows[r]] -= x[r]`` for each row ``r`` of ``x`` in turn (``np.subtract.at(out,
    rows, x)``, the same sums in the same order, without its per-element dispatch)."""
    for r in range(x.shape[0]):
        dst = out[rows[r]]
        for k in range(x.shape[1]):
            dst[k] -= x[r, k]


@njit(cache=True, nogil=True)
def window_sums(x, width_steps):  # pragma: no cover - numba
    """(m, n): the sum of each row of ``x`` (m, n), periodic, uniform within each step, over
    ``(k + 1/2 - width_steps, k + 1/2)``, clipped to [0, 1] (the expected edges in a
    window before each step's middle)."""
    m, n = x.shape
    out = np.empty((m, n))
    cum = np.empty(n + 1)
    # the window's lower end, the same for every row: its step, share and wraps
    lo_i = np.empty(n, np.int64)
    lo_f = np.empty(n)
    lo_w = np.empty(n)
    for k in range(n):
        lo = k + 0.5 - width_steps
        w = math.floor(lo / n)
        rr = lo - w * n
        i = min(int(rr), n - 1)
        lo_i[k] = i
        lo_f[k] = rr - i
        lo_w[k] = w
    for r in range(m):
        cum[0] = 0.0
        for k in range(n):
            cum[k + 1] = cum[k] + x[r, k]
        total = cum[n]
        for k in range(n):
            i = lo_i[k]
            c_lo = cum[i] + lo_f[k] * (cum[i + 1] - cum[i]) + lo_w[k] * total
            c_hi = cum[k] + 0.5 * x[r, k]
            out[r, k] = min(max(c_hi - c_lo, 0.0), 1.0)
    return out


@njit(cache=True, nogil=True)
def two_state_first_crossing(p_up, p_dn, low0, inside, conv):  # pragma: no cover - numba
    """The low/high comparator chain of ``architectures._first_crossing``, into ``conv``:
    per step the probability of the first rising edge (low -> high) from ``low0``."""
    lo = low0
    hi = 1.0 - low0
    for k in range(p_up.shape[0]):
        if not inside[k]:
            break
        up = lo * p_up[k]
        dn = hi * p_dn[k]
        conv[k] = up
        lo = lo - up + dn
        hi = hi - dn


@njit(cache=True, nogil=True, fastmath=True)
def _advance_traps(
    rk, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, cell_v,
    u, tail, out_av, out_edge, out_high, out_mass, out_e, surv,
):  # pragma: no cover - numba  # fmt: skip
    """:func:`advance_cycle` (not absorbing, the same arithmetic), also writing the last
    avalanche's trap value ``out_e[c, k] = sum_j u[j] cell_v[c, j] + tail[0] tail[2 + c]``
    at each step's start (``cell_v[c, j]`` the step mean of ``exp(-age / tau_c)`` in
    cell ``j``; class 0 inside the cell loop)."""
    n_c = u.shape[0]
    n_tr = ap_rate.shape[0]
    cur = np.empty(n_c + 1)
    nxt = np.empty(n_c + 1)
    _put(cur, 0, u)
    cv0 = cell_v[0]
    r_prev = -1.0  # carriers are >= 0: the first step computes the survivals
    for k in range(rk.shape[0]):
        r = rk[k]
        out_e[0, k] = tail[0] * tail[2]  # class 0 completed in the cell loop below
        for c in range(1, n_tr):
            e = tail[0] * tail[2 + c]
            for j in range(n_c):
                e += cur[j] * cell_v[c, j]
            out_e[c, k] = e
        if r != r_prev:
            r_prev = r
            _cell_survivals(r, cl, ea, surv)
        a_t = _tail_avalanches(r, tail, tail_kappa, ap_rate)
        high = 0.0
        av = a_t
        edge = a_t
        e0 = 0.0
        for j in range(n_c):
            m = cur[j]
            s = m * surv[j]
            a = m - s
            high += m * hf[j]
            av += a
            edge += a * ef[j]
            e0 += m * cv0[j]
            nxt[j + 1] = s
        out_e[0, k] += e0
        out_mass[k] = 1.0
        in_t = nxt[n_c]
        tail[0] -= a_t
        out_high[k] = high
        _tail_join(tail, in_t, tail_cin, tail_rho, ap_cin, ap_rho)
        nxt[0] = av
        out_av[k] = av
        out_edge[k] = edge
        cur, nxt = nxt, cur
    _take(u, cur, 0)


@njit(cache=True, nogil=True)
def _older_traps(av, e, ap_rate, ap_rho, kappa, out):  # pragma: no cover - numba
    """``out[k] = sum_c ap_rate[c] (A_c(k) - e[c, k])`` clipped at 0, with the periodic
    ``A_c(k) = rho_c A_c(k - 1) + kappa_c av[k - 1]``: releases per step of the traps
    older than the last avalanche's (``spad_chain.pending_trap_carriers``)."""
    n = av.shape[0]
    out[:] = 0.0
    for c in range(ap_rate.shape[0]):
        rho = ap_rho[c]
        a0 = 0.0
        w = 1.0
        for m in range(n):
            a0 += w * av[n - 1 - m]
            w *= rho
        a = kappa[c] * a0 / (1.0 - w)
        for k in range(n):
            if k > 0:
                a = rho * a + kappa[c] * av[k - 1]
            out[k] += ap_rate[c] * (a - e[c, k])
    for k in range(n):
        out[k] = max(out[k], 0.0)


@njit(cache=True, nogil=True)
def steady_state_traps(
    rk, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, paralyzable,
    cell_v, kappa, tol, max_cycles, u, tail, out_av, out_edge, out_high, out_mass, out_extra,
):  # pragma: no cover - numba  # fmt: skip
    """:func:`steady_state` with the releases of older traps fed back as carriers.

    Each cycle runs with ``rk + out_extra`` and then sets ``out_extra`` from that
    cycle's avalanches (rising edges when ``paralyzable``: restarts fill no trap in the
    Monte-Carlo; the chain's own hazard of the last one still counts them, which the
    clip at 0 of :func:`_older_traps` bounds) and trap values (:func:`_older_traps`):
    at the fixed point the two agree. Stops when neither the state nor ``out_extra``
    moves by more than ``tol`` over a cycle; the state and ``out_extra`` together are
    Aitken-accelerated as in :func:`steady_state`, the state then renormalised to
    mass 1 (an extrapolated entry clipped at 0 would otherwise add mass that no later
    cycle removes).
    """
    n = rk.shape[0]
    n_c = u.shape[0]
    n_s = n_c + tail.shape[0]
    n_tr = ap_rate.shape[0]
    n_x = n_s + n  # the state, then the older-trap carriers (extrapolated with it)
    x = np.empty(n_x)
    prev = np.empty(n_x)
    d_old = np.zeros(n_x)
    surv = np.empty(n_c)
    e = np.empty((n_tr, n))
    r = np.empty(n)
    new_extra = np.empty(n)
    have_old = False
    for it in range(max_cycles):
        _put(prev, 0, u)
        _put(prev, n_c, tail)
        _put(prev, n_s, out_extra)
        for k in range(n):
            r[k] = rk[k] + out_extra[k]
        _advance_traps(r, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho,
                       tail_cin, cell_v, u, tail, out_av, out_edge, out_high, out_mass, e,
                       surv)  # fmt: skip
        # the avalanches that fill traps: all, but paralyzable restarts fill none
        _older_traps(out_edge if paralyzable else out_av, e, ap_rate, ap_rho, kappa, new_extra)
        dx = 0.0
        for k in range(n):
            dx = max(dx, abs(new_extra[k] - out_extra[k]))
            out_extra[k] = new_extra[k]
        _put(x, 0, u)
        _put(x, n_c, tail)
        _put(x, n_s, out_extra)
        d = 0.0
        for j in range(n_c + 1):
            d = max(d, abs(x[j] - prev[j]))
        if d <= tol and dx <= tol:
            return it + 1
        num = 0.0
        den = 0.0
        for j in range(n_x):
            dn = x[j] - prev[j]
            num += dn * d_old[j]
            den += d_old[j] * d_old[j]
            d_old[j] = dn
        if have_old and den > 0.0:
            lam = num / den
            if 0.0 < lam < 0.9:
                f = lam / (1.0 - lam)
                _extrapolate_state(u, tail, d_old, f)
                for k in range(n):
                    out_extra[k] = max(out_extra[k] + f * d_old[n_s + k], 0.0)
                have_old = False
                continue
        have_old = True
    return max_cycles


@njit(cache=True, nogil=True)
def solve_rows_traps(
    rows, cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, paralyzable,
    cell_v, kappa, tol, max_cycles, u, tail, out_av, out_edge, out_high, out_mass, out_extra,
    cycles,
):  # pragma: no cover - numba  # fmt: skip
    """:func:`steady_state_traps` of every row of ``rows`` (m, n) in one call, each from
    its state ``u[r]``, ``tail[r]`` (e.g. :func:`solve_rows` run for 0 cycles) and
    older-trap carriers ``out_extra[r]`` (``macro_pixel._solve_rows``)."""
    for r in range(rows.shape[0]):
        cycles[r] = steady_state_traps(
            rows[r], cl, ea, ef, hf, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin,
            paralyzable, cell_v, kappa, tol, max_cycles, u[r], tail[r], out_av[r], out_edge[r],
            out_high[r], out_mass[r], out_extra[r],
        )  # fmt: skip


@njit(cache=True, nogil=True)
def _pchip_edge(m0, m1):  # pragma: no cover - numba
    """End derivative of PCHIP on unit spacing (scipy's ``PchipInterpolator._edge_case``:
    the one-sided three-point estimate, kept shape-preserving; Moler, *Numerical
    Computing with MATLAB*, 3.6)."""
    d = (3.0 * m0 - m1) / 2.0
    if np.sign(d) != np.sign(m0):
        return 0.0
    if np.sign(m0) != np.sign(m1) and abs(d) > 3.0 * abs(m0):
        return 3.0 * m0
    return d


@njit(cache=True, nogil=True)
def pchip_cumulative(per_step, x):  # pragma: no cover - numba
    """The cumulative sum of ``per_step`` (its value ``c_i`` at the integer ``i``, ``c_0 = 0``)
    interpolated at ``x`` (in steps, inside ``[0, n]``) by the monotone piecewise cubic
    Hermite interpolant (PCHIP: Fritsch and Carlson, SIAM J. Numer. Anal. 17, 238
    (1980); derivatives the weighted harmonic mean of the neighbouring slopes, zero at
    a change of sign, as ``scipy.interpolate.PchipInterpolator`` on unit spacing)."""
    n = per_step.shape[0]
    cum = np.empty(n + 1)
    cum[0] = 0.0
    for i in range(n):
        cum[i + 1] = cum[i] + per_step[i]
    d = np.zeros(n + 1)
    if n == 1:
        d[0] = d[1] = per_step[0]
    else:
        for i in range(1, n):
            m0 = per_step[i - 1]
            m1 = per_step[i]
            if np.sign(m0) != np.sign(m1) or m0 == 0.0 or m1 == 0.0:
                d[i] = 0.0
            else:
                d[i] = 1.0 / ((3.0 / m0 + 3.0 / m1) / 6.0)
        d[0] = _pchip_edge(per_step[0], per_step[1])
        d[n] = _pchip_edge(per_step[n - 1], per_step[n - 2])
    out = np.empty(x.shape[0])
    for q in range(x.shape[0]):
        xi = x[q]
        i = min(max(int(math.floor(xi)), 0), n - 1)
        s = xi - i
        m = per_step[i]
        t = d[i] + d[i + 1] - 2.0 * m
        out[q] = ((t * s + (m - d[i] - t)) * s + d[i]) * s + cum[i]
    return out


@njit(cache=True, nogil=True)
def add_signal_rows(rates, spads, nodes, t0, flux_dt, period, m_lo, m_hi, out):  # pragma: no cover
    """Add to ``out[spads[r]]`` the signal of each row of ``rates`` (m, n_t) integrated over the
    steps between ``nodes`` (``expected.rates.signal_counts``): the row's cumulative signal
    (piecewise linear) at the nodes of every winding ``m_lo..m_hi``, differenced."""
    n_rows, n_t = rates.shape
    n_nodes = nodes.shape[0]
    cum = np.empty(n_t + 1)
    acc = np.empty(n_nodes)
    n_w = m_hi - m_lo + 1
    ii = np.empty((n_w, n_nodes), np.int64)
    ff = np.empty((n_w, n_nodes))
    for w in range(n_w):
        for q in range(n_nodes):
            x = min(max((nodes[q] + (m_lo + w) * period - t0) / flux_dt, 0.0), float(n_t))
            i = min(int(x), n_t - 1)
            ii[w, q] = i
            ff[w, q] = x - i
    for r in range(n_rows):
        cum[0] = 0.0
        for i in range(n_t):
            cum[i + 1] = cum[i] + rates[r, i] * flux_dt
        acc[:] = 0.0
        for w in range(n_w):
            for q in range(n_nodes):
                i = ii[w, q]
                f = ff[w, q]
                acc[q] += cum[i] * (1.0 - f) + cum[i + 1] * f
        row = out[spads[r]]
        for q in range(n_nodes - 1):
            row[q] += acc[q + 1] - acc[q]


@njit(cache=True, nogil=True)
def periodic_convolve(x, shift, weight):  # pragma: no cover - numba
    """(m, n): each row of ``x`` (m, n) convolved periodically with the weights ``weight[s]``
    at the shifts ``shift[s]`` (a value at ``k`` moves to ``k + shift[s]``), the shifts
    summed in their order (``expected.macro_pixel._convolve``)."""
    m, n = x.shape
    out = np.zeros((m, n))
    for s in range(shift.shape[0]):
        sh = shift[s] % n
        w = weight[s]
        for r in range(m):
            for k in range(n - sh):
                out[r, k + sh] += w * x[r, k]
            for k in range(n - sh, n):
                out[r, k + sh - n] += w * x[r, k]
    return out


_SPLINE_R = math.sqrt(3.0) - 2.0  # root of r^2 + 4 r + 1 = 0 inside the unit circle


@njit(cache=True, nogil=True)
def periodic_spline(y, x):  # pragma: no cover - numba
    r"""(m, q): the periodic cubic spline through ``y[r, i]`` at the integers ``i = 0..n-1``
    (period ``n``) evaluated at ``x`` (q,) in ``[0, n]``.

    Its second derivatives solve the cyclic system
    :math:`M_{i-1} + 4 M_i + M_{i+1} = 6 (y_{i+1} - 2 y_i + y_{i-1})` (de Boor, *A
    Practical Guide to Splines*, ch. IV), whose circulant matrix factors as
    :math:`-\tfrac{1}{\rho}(1 - \rho S)(1 - \rho S^{-1})`, :math:`\rho = \sqrt3 - 2`, ``S``
    the cyclic shift: two first-order periodic recursions, each started from its
    geometric series (``|rho|^k`` below 1e-34 after 60 terms); then the usual form
    :math:`(1-s) y_i + s y_{i+1} + ((1-s)^3 - (1-s)) M_i / 6 + (s^3 - s) M_{i+1} / 6`.
    """
    m, n = y.shape
    q = x.shape[0]
    out = np.empty((m, q))
    rho = _SPLINE_R
    n_geo = min(n, 60)
    scale = 1.0 / (1.0 - rho**n)
    d = np.empty(n)
    w = np.empty(n)
    mm = np.empty(n)
    for r in range(m):
        for i in range(n):
            d[i] = 6.0 * (y[r, (i + 1) % n] - 2.0 * y[r, i] + y[r, (i - 1) % n])
        # (1 - rho S) w = d: w_i = d_i + rho w_{i-1}
        acc = 0.0
        pw = 1.0
        for k in range(n_geo):
            acc += pw * d[(n - k) % n]
            pw *= rho
        w[0] = acc * scale
        for i in range(1, n):
            w[i] = d[i] + rho * w[i - 1]
        # (1 - rho S^-1) v = w: v_i = w_i + rho v_{i+1}; M = -rho v
        acc = 0.0
        pw = 1.0
        for k in range(n_geo):
            acc += pw * w[(n - 1 + k) % n]
            pw *= rho
        mm[n - 1] = acc * scale
        for i in range(n - 2, -1, -1):
            mm[i] = w[i] + rho * mm[i + 1]
        for i in range(n):
            mm[i] *= -rho / 6.0
        for p in range(q):
            xi = x[p]
            i = min(max(int(math.floor(xi)), 0), n - 1)
            s = xi - i
            i1 = i + 1 if i + 1 < n else 0
            t = 1.0 - s
            cub = (t * t * t - t) * mm[i] + (s * s * s - s) * mm[i1]
            out[r, p] = t * y[r, i] + s * y[r, i1] + cub
    return out
