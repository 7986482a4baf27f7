r"""numba kernels of the SST level covariance from the per-SPAD chain (private; ``expected.noise``).

One SPAD's output indicator :math:`X(t)` (high or low). For two samples
:math:`s < t` the joint probability splits by whether the SPAD avalanches in
:math:`(s, t]`:

- **term 1**, no avalanche in :math:`(s, t]`: the output is high at both iff
  the last avalanche :math:`\lambda` before :math:`s` is in :math:`(t-h, s]`,
  so :math:`T_1(s,t) = \sum_i \nu_i\,S_i(t)\,|\mathrm{step}_i \cap (t-h, s]| / \Delta`
  with :math:`\nu_i` the avalanche probability of step :math:`i` (taken
  uniform within the step) and :math:`S_i(t)` the chain's probability of no
  avalanche from step :math:`i` to :math:`t` (1 in a non-paralyzable dead
  time). The intervals are intersected exactly at the sample times, so the
  structure "a pulse starts between two samples and ends a pulse width later"
  is exact however the samples sit on the chain's grid (:func:`term1`).
- **term 2**, an avalanche in :math:`(s, t]` (successive pulses, re-triggers,
  restarts): the chain's state at :math:`s` restricted to "high" is injected
  as a sub-probability state and propagated; its avalanches after :math:`s`
  restart the age and are read out at every later sample, across the cycle
  boundary into the next ``n_lag`` cycles (:func:`term2`). Within a step the
  avalanche probability is split linearly and a cell's ages are uniform:
  errors of first order in the step in a term that is itself second order in
  the pulse probabilities. A later sample in the same step as :math:`s` (phase
  skews put samples of neighbouring phases closer than one step) gets the
  share :math:`t - s` (in steps) of the avalanches in the step of a SPAD high
  at :math:`s` (the same linear split); before it was read from the next step
  on only, those pairs had no term 2 (at a bright return 8.8e-3 of a per-SPAD
  covariance of 7.2e-2) and the covariance was not positive definite (issue 12;
  ``tests/expected/test_sst_cov_skew.py``). Two samples at the same instant
  (sorted, the later index counts as later) get term 1 of the diagonal.

Jitter enters term 1 only, as a common shift of both samples; :math:`p_c` and
term 2 have none, so at a return bright enough that the outputs are high with
probability ~1 the matrix is not exactly a covariance: at 150 ps FWHM and 300
photons a cycle on 16 SPADs the least eigenvalue is -4e-3 per SPAD, -6.3 over the
macro-pixel without skew and -52 at a +-110 ps one (diagonal ~3900, 1000 cycles;
positive without jitter); at 100 photons -0.84 at one of 12 skews (+0.08 without
jitter). Not done (open, docs/calibration.md, Left for later).

Crosstalk between two SPADs (``expected.noise``, ``crosstalk="response"``): the
covariance of a SPAD's output with its own avalanches (term 2's columns, ``kav``; a
restart for the samples after the avalanche, :func:`carrier_response`), a target's
response to one more carrier (:func:`carrier_response`) and their product summed over
the steps and links (:func:`response_pairs_cov`).

The per-SPAD covariance is :math:`T_1 + T_2 - p_c(s) p_c(t)` with
:math:`p_c` the chain's own read-out of the high probability at the samples,
so that the covariance of far-apart samples goes to zero exactly (a column
whose state has relaxed to :math:`p_c(s)` times the unconditional state is
stopped there).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["diag_log_survival", "read_high", "term1", "term2"]


@njit(cache=True, nogil=True)
def _survival(r, cl, ea, out):  # pragma: no cover - numba
    for j in range(cl.shape[0]):
        out[j] = math.exp(-r * (1.0 - cl[j])) * ea[j]


@njit(cache=True, nogil=True)
def _tail_hazard(r, tail, col, tail_kappa, ap_rate):  # pragma: no cover - numba
    g_t = 1.0 - tail[1, col] * tail_kappa
    h_t = r * g_t
    for c in range(ap_rate.shape[0]):
        h_t += g_t * ap_rate[c] * tail[2 + c, col]
    return -math.expm1(-h_t)


@njit(cache=True, nogil=True)
def diag_log_survival(rk, cl, ea, depth):  # pragma: no cover - numba
    """(n, depth + 1): ``L[i, d]`` = log of the probability of no avalanche over the ``d``
    steps after an avalanche in step ``i`` (step ``i + 1 + e`` seen in cell ``e``)."""
    n = rk.shape[0]
    n_c = cl.shape[0]
    out = np.zeros((n, depth + 1))
    for i in range(n):
        acc = 0.0
        for e in range(depth):
            k = (i + 1 + e) % n
            j = min(e, n_c - 1)
            acc += -rk[k] * (1.0 - cl[j]) + math.log(max(ea[j], 1e-300))
            out[i, e + 1] = acc
    return out


@njit(cache=True, nogil=True)
def _s_hat(s_tab, surv_tab, i, t):  # pragma: no cover - numba
    """No avalanche from step ``i`` (absolute) to the time ``t`` (absolute, in steps)."""
    n = surv_tab.shape[0]
    n_c = surv_tab.shape[1]
    m = int(math.floor(t))
    if m <= i:
        return 1.0
    d = m - i - 1
    if d >= s_tab.shape[1]:
        return 0.0
    sig = surv_tab[m % n, min(d, n_c - 1)]
    return s_tab[i % n, d] * (1.0 - (t - m) * (1.0 - sig))


@njit(cache=True, nogil=True)
def term1(s, cyc, aval, log_s, rk, cl, ea, hc, shifts, weights):  # pragma: no cover
    """Term 1 for the sample pairs ``(a, b)`` with ``t_rel[a] <= t_rel[b] + cyc n`` (module
    notes), jitter as a common shift of both samples (``shifts`` [steps], ``weights``).

    ``s`` (n_s,) sample times [steps]; returns (n_s, n_s) with entry ``[a, b]`` for sample
    ``a`` in cycle 0 and ``b`` in cycle ``cyc`` (0 where ``b`` is not later than ``a``; ``s``
    sorted, a sample tied with ``a`` counts as later when ``b > a``).
    """
    ns = s.shape[0]
    n = rk.shape[0]
    n_c = cl.shape[0]
    s_tab = np.exp(log_s)
    surv_tab = np.empty((n, n_c))
    for k in range(n):
        _survival(rk[k], cl, ea, surv_tab[k])
    out = np.zeros((ns, ns))
    for a in range(ns):
        for b in range(ns):
            tb = s[b] + cyc * n
            if tb < s[a] or (cyc == 0 and b < a):  # sorted: b > a later or tied
                continue
            if tb - s[a] >= hc + 1e-12:
                continue
            acc = 0.0
            for q in range(shifts.shape[0]):
                sa = s[a] - shifts[q]
                sb = tb - shifts[q]
                lo = sb - hc
                i0 = int(math.floor(lo))
                i1 = int(math.floor(sa))
                v = 0.0
                for i in range(i0, i1 + 1):
                    ov = min(sa, i + 1.0) - max(lo, float(i))
                    if ov <= 0.0:
                        continue
                    v += aval[i % n] * ov * _s_hat(s_tab, surv_tab, i, sb)
                acc += weights[q] * v
            out[a, b] = acc
    return out


@njit(cache=True, nogil=True)
def read_high(u, tail, col, surv, q_t, f, hc):  # pragma: no cover - numba
    """P(high at the time ``f`` steps after the instant) from a column's state at the instant."""
    n_c = u.shape[0]
    v = tail[0, col] * f * q_t
    for j in range(n_c):
        x = u[j, col]
        if x == 0.0:
            continue
        a = f * (1.0 - surv[j])
        hs = min(max(hc - j - f, 0.0), 1.0)
        v += x * ((1.0 - a) * hs + a)
    return v


@njit(cache=True, nogil=True)
def _advance(
    r, u, tail, col, surv, q_t, tail_cin, tail_rho, ap_cin, ap_rho, to_u
):  # pragma: no cover  # noqa: E501
    """One step of a column (cells oldest first, as ``_kernels.advance_cycle``); returns the
    avalanches of the step. They go to cell 0 of ``to_u[:, col]`` (the same array: restart)."""
    n_c = u.shape[0]
    n_tr = ap_rho.shape[0]
    a_t = tail[0, col] * q_t
    av = a_t
    t0 = tail[0, col] - a_t
    m = u[n_c - 1, col]
    a = m * (1.0 - surv[n_c - 1])
    av += a
    in_t = m - a
    for j in range(n_c - 2, -1, -1):
        m = u[j, col]
        a = m * (1.0 - surv[j])
        av += a
        u[j + 1, col] = m - a
    tot = t0 + in_t
    if tot > 0.0:
        tail[1, col] = (t0 * tail[1, col] + in_t * tail_cin) / tot
        for c in range(n_tr):
            tail[2 + c, col] = (t0 * tail[2 + c, col] + in_t * ap_cin[c]) / tot
    tail[0, col] = tot
    tail[1, col] *= tail_rho
    for c in range(n_tr):
        tail[2 + c, col] *= ap_rho[c]
    u[0, col] = 0.0
    to_u[0, col] += av
    return av


@njit(cache=True, nogil=True)
def _stationary(
    rk, cl, ea, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, u0, tail0
):  # pragma: no cover - numba  # fmt: skip
    """The unconditional (periodic steady) state at every step instant of the cycle from
    ``u0``, ``tail0``: ``(us, ts, surv_all, q_all, nu)``, the cells (n + 1, n_c) and tail
    (n + 1, n_tl) at each instant, the cells' survivals and the tail's hazard per step,
    and ``nu`` (n,) the avalanche probability per step."""
    n = rk.shape[0]
    n_c = u0.shape[0]
    n_tl = tail0.shape[0]
    us = np.empty((n + 1, n_c))
    ts = np.empty((n + 1, n_tl))
    # element loops, not slices assigned from arrays, and the column index an int64, not
    # the literal 0: no shape-mismatch message nor Literal[int] signature for numba to
    # compile in each process (tests/expected/test_kernels_reference.py)
    c0 = np.int64(0)
    cu = np.empty((n_c, 1))
    ct = np.empty((n_tl, 1))
    for j in range(n_c):
        cu[j, 0] = u0[j]
    for j in range(n_tl):
        ct[j, 0] = tail0[j]
    surv_all = np.empty((n, n_c))
    q_all = np.empty(n)
    nu = np.empty(n)
    for k in range(n):
        for j in range(n_c):
            us[k, j] = cu[j, 0]
        for j in range(n_tl):
            ts[k, j] = ct[j, 0]
        _survival(rk[k], cl, ea, surv_all[k])
        q_all[k] = _tail_hazard(rk[k], ct, c0, tail_kappa, ap_rate)
        nu[k] = _advance(
            rk[k], cu, ct, c0, surv_all[k], q_all[k], tail_cin, tail_rho, ap_cin, ap_rho, cu
        )
    for j in range(n_c):
        us[n, j] = cu[j, 0]
    for j in range(n_tl):
        ts[n, j] = ct[j, 0]
    return us, ts, surv_all, q_all, nu


@njit(cache=True, nogil=True)
def _sample_levels(us, ts, surv_all, q_all, s, hc):  # pragma: no cover - numba
    """``first`` (n + 1,): the first sample (sorted ``s``) in each step or later; ``p_c``
    (n_s,): the chain's read-out of P(high) at the samples."""
    n = surv_all.shape[0]
    n_c = us.shape[1]
    n_tl = ts.shape[1]
    ns = s.shape[0]
    c0 = np.int64(0)
    cu = np.empty((n_c, 1))
    ct = np.empty((n_tl, 1))
    first = np.full(n + 1, ns, np.int64)
    for b in range(ns - 1, -1, -1):
        first[int(math.floor(s[b]))] = b
    for k in range(n - 1, -1, -1):
        first[k] = min(first[k], first[k + 1])
    p_c = np.empty(ns)
    for b in range(ns):
        m = int(math.floor(s[b]))
        for j in range(n_c):
            cu[j, 0] = us[m, j]
        for j in range(n_tl):
            ct[j, 0] = ts[m, j]
        p_c[b] = read_high(cu, ct, c0, surv_all[m], q_all[m], s[b] - m, hc)
    return first, p_c


@njit(cache=True, nogil=True)
def _taper(lag, band, taper):  # pragma: no cover - numba
    """Weight of a response ``lag`` steps after its start: 1 up to ``band - taper``, a
    raised cosine down to 0 at ``band`` (no step where a truncated response ends)."""
    if lag <= band - taper:
        return 1.0
    if lag >= band:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * (lag - (band - taper)) / taper))


@njit(cache=True, nogil=True)
def term2(
    rk, cl, ea, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, u0, tail0,
    s, hc, n_lag, tol, kav, band, taper,
):  # pragma: no cover - numba  # fmt: skip
    r"""Term 2 and the chain's read-out ``p_c`` (module notes).

    ``rk`` (n,) carriers per step; ``u0``, ``tail0`` the periodic steady state at the
    cycle's start; ``s`` (n_s,) sample times in steps, sorted, in ``[0, n)``; ``hc`` the
    output-high time in steps. Returns ``(t2, p_c, steps)``: ``t2`` (n_lag + 1, n_s, n_s),
    ``t2[c, a, b]`` for sample ``a`` in cycle 0 and ``b`` in cycle ``c`` (later than
    ``a``); ``steps`` the column-steps run (cost).

    ``kav`` (n_s, band + 1), filled unless it has no rows: ``kav[a, l]`` the covariance
    of the output at ``s[a]`` with an avalanche in step ``floor(s[a]) + l``,
    :math:`P(X(s) = 1, N_k = 1) - p_c(s)\,\nu_k`, from the same columns (their avalanches),
    times :func:`_taper` of ``l`` (:func:`carrier_response` the steps before).
    """
    n = rk.shape[0]
    n_c = u0.shape[0]
    n_tl = tail0.shape[0]
    ns = s.shape[0]
    c0 = np.int64(0)
    us, ts, surv_all, q_all, nu = _stationary(
        rk, cl, ea, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, u0, tail0
    )
    first, p_c = _sample_levels(us, ts, surv_all, q_all, s, hc)
    t2 = np.zeros((n_lag + 1, ns, ns))
    au = np.zeros((n_c, 1))
    at = np.zeros((n_tl, 1))
    bu = np.zeros((n_c, 1))
    bt = np.zeros((n_tl, 1))
    merge_after = int(math.ceil(hc)) + 2
    steps = 0
    for a in range(ns):
        m = int(math.floor(s[a]))
        f = s[a] - m
        sv = surv_all[m]
        # inject: the state at the instant m, restricted to "high at s[a]"
        au[:, 0] = 0.0
        at[:, 0] = 0.0
        bu[:, 0] = 0.0
        bt[:, 0] = 0.0
        for j in range(1, n_tl):
            at[j, 0] = ts[m, j]
            bt[j, 0] = ts[m, j]
        aval = ts[m, 0] * q_all[m]
        bsum = 0.0
        for j in range(n_c):
            x = us[m, j]
            if x == 0.0:
                continue
            aval += x * (1.0 - sv[j])
            hs = min(max(hc - j - f, 0.0), 1.0)
            if hs > 0.0:
                if j + 1 < n_c:
                    au[j + 1, 0] = x * sv[j] * hs
                bsum += x * (1.0 - sv[j]) * hs
        au[0, 0] = f * aval
        if kav.shape[0] > 0:  # high at s and an avalanche in its step, before or after it
            kav[a, 0] = f * aval + (1.0 - f) * bsum - p_c[a] * nu[m]
        # the avalanches in (s, m+1] of a SPAD high at s: their age is known to within
        # (s, m+1], not a whole step; their pulse is read exactly (like term 1) until they
        # avalanche again, as one mass ``cm`` in cell ``cj``
        cm = (1.0 - f) * bsum
        # a later sample in the same step (phase skews bring two samples within one step):
        # high at both with an avalanche between them, the share (s_b - s_a) of ``bsum``
        # (linear within the step, as ``cm``; the loop below reads from step m + 1 on)
        for b in range(first[m], first[m + 1]):
            if s[b] > s[a]:
                t2[0, a, b] = (s[b] - s[a]) * bsum
        cj = 0
        span = m + 1.0 - s[a]
        mass = p_c[a]
        merged = False
        g = m + 1
        while g < (n_lag + 1) * n:
            k = g % n
            cyc = g // n
            # read the samples of this step that are later than s[a]
            for b in range(first[k], first[k + 1]):
                tb = s[b] + cyc * n
                if tb <= s[a]:
                    continue
                fb = s[b] - k
                v = read_high(bu, bt, c0, surv_all[k], _tail_hazard(rk[k], bt, c0, tail_kappa,
                                                                    ap_rate), fb, hc)  # fmt: skip
                if not merged:
                    # A's avalanches before the sample are new pulses: high at it
                    v += fb * (at[0, 0] * _tail_hazard(rk[k], at, c0, tail_kappa, ap_rate))
                    for j in range(n_c):
                        v += fb * au[j, 0] * (1.0 - surv_all[k, j])
                    if cm > 0.0:
                        ac = fb * (1.0 - surv_all[k, min(cj, n_c - 1)])
                        hi = min(max((m + 1.0 - (tb - hc)) / span, 0.0), 1.0) if span > 0 else 0.0
                        v += cm * ((1.0 - ac) * hi + ac)
                t2[cyc, a, b] = v
            # relaxed to p_c(s) x the unconditional state: the rest of the covariance is 0
            if merged and (g - m) % 4 == 0:
                d = abs(bt[0, 0] - mass * ts[k, 0]) + abs(
                    bt[0, 0] * bt[1, 0] - mass * ts[k, 0] * ts[k, 1]
                )
                for j in range(n_c):
                    d += abs(bu[j, 0] - mass * us[k, j])
                if d <= tol * mass:
                    for gg in range(g, (n_lag + 1) * n):
                        kk = gg % n
                        cc = gg // n
                        for b in range(first[kk], first[kk + 1]):
                            if s[b] + cc * n > s[a]:
                                t2[cc, a, b] = mass * p_c[b]
                    break
            surv = surv_all[k]
            qb = _tail_hazard(rk[k], bt, c0, tail_kappa, ap_rate)
            av_k = _advance(rk[k], bu, bt, c0, surv, qb, tail_cin, tail_rho, ap_cin, ap_rho, bu)
            steps += 1
            if not merged:
                qa = _tail_hazard(rk[k], at, c0, tail_kappa, ap_rate)
                av_k += _advance(rk[k], au, at, c0, surv, qa, tail_cin, tail_rho, ap_cin, ap_rho,
                                 bu)  # fmt: skip
                steps += 1
                if cm > 0.0:
                    ac = cm * (1.0 - surv[min(cj, n_c - 1)])
                    bu[0, 0] += ac
                    cm -= ac
                    av_k += ac
                cj += 1
                if g - m >= merge_after:
                    if cj < n_c:
                        bu[cj, 0] += cm
                    elif cm > 0.0:  # past the cells: into the tail, with its entry means
                        tot = bt[0, 0] + cm
                        bt[1, 0] = (bt[0, 0] * bt[1, 0] + cm * tail_cin) / tot
                        for c in range(ap_cin.shape[0]):
                            bt[2 + c, 0] = (bt[0, 0] * bt[2 + c, 0] + cm * ap_cin[c]) / tot
                        bt[0, 0] = tot
                    cm = 0.0
                    ma, mb = at[0, 0], bt[0, 0]
                    tot = ma + mb
                    if tot > 0.0:
                        for c in range(1, n_tl):
                            bt[c, 0] = (ma * at[c, 0] + mb * bt[c, 0]) / tot
                    bt[0, 0] = tot
                    for j in range(n_c):
                        bu[j, 0] += au[j, 0]
                    merged = True
            if kav.shape[0] > 0 and g - m <= band:
                kav[a, g - m] = (av_k - p_c[a] * nu[k]) * _taper(g - m, band, taper)
            g += 1
    return t2, p_c, steps


@njit(cache=True, nogil=True)
def saturated_pair_cov(pa, pb, p11, max_level):  # pragma: no cover - numba
    """Covariance of ``min(S_a, L)`` and ``min(S_b, L)``, ``S = sum_i X_i``, independent SPADs
    with marginals ``pa``, ``pb`` and joint ``p11 = P(X_ia = X_ib = 1)`` (bivariate
    Poisson-binomial by direct convolution, as ``_kernels.poisson_binomial``)."""
    n = pa.shape[0]
    d = np.zeros((n + 1, n + 1))
    nxt = np.zeros((n + 1, n + 1))
    d[0, 0] = 1.0
    for i in range(n):
        q11 = min(max(p11[i], max(pa[i] + pb[i] - 1.0, 0.0)), min(pa[i], pb[i]))
        q10 = pa[i] - q11
        q01 = pb[i] - q11
        q00 = 1.0 - q11 - q10 - q01
        nxt[: i + 2, : i + 2] = 0.0
        for x in range(i + 1):
            for y in range(i + 1):
                v = d[x, y]
                if v == 0.0:
                    continue
                nxt[x, y] += v * q00
                nxt[x + 1, y] += v * q10
                nxt[x, y + 1] += v * q01
                nxt[x + 1, y + 1] += v * q11
        for x in range(i + 2):
            for y in range(i + 2):
                d[x, y] = nxt[x, y]
    ea = 0.0
    eb = 0.0
    eab = 0.0
    for x in range(n + 1):
        for y in range(n + 1):
            v = d[x, y]
            mx = min(x, max_level)
            my = min(y, max_level)
            ea += v * mx
            eb += v * my
            eab += v * mx * my
    return eab - ea * eb


@njit(cache=True, nogil=True)
def crosstalk_pairs_cov(s, cyc, x_tot, hc, d):  # pragma: no cover - numba
    r"""Covariance of two SPADs' outputs from crosstalk pairs (first order).

    A pair (source avalanche at :math:`\tau`, its target's at :math:`\tau + d`) puts a
    pulse of width :math:`h` on both; the samples :math:`s` (cycle 0) and :math:`t`
    (cycle ``cyc``) share it when one pulse covers :math:`s` and the other :math:`t`:
    :math:`\sum_\tau x(\tau)\,(|(s-h, s] \cap (t-d-h, t-d]| + |(t-h, t] \cap
    (s-d-h, s-d]|)`, :math:`x` (per step, uniform within it) the pairs' probability
    summed over the macro-pixel. ``s`` in steps, ``d`` the delay in steps.
    """
    ns = s.shape[0]
    n = x_tot.shape[0]
    out = np.zeros((ns, ns))
    for a in range(ns):
        for b in range(ns):
            ta = s[a]
            tb = s[b] + cyc * n
            if cyc == 0 and tb < ta:
                continue
            if abs(tb - ta) >= hc + d:
                continue
            v = 0.0
            for lo1, hi1, lo2, hi2 in ((ta - hc, ta, tb - d - hc, tb - d),
                                       (tb - hc, tb, ta - d - hc, ta - d)):  # fmt: skip
                lo = max(lo1, lo2)
                hi = min(hi1, hi2)
                if hi <= lo:
                    continue
                for i in range(int(math.floor(lo)), int(math.floor(hi)) + 1):
                    ov = min(hi, i + 1.0) - max(lo, float(i))
                    if ov > 0.0:
                        v += x_tot[i % n] * ov
            out[a, b] = v
    return out


@njit(cache=True, nogil=True)
def carrier_response(
    rk, cl, ea, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, u0, tail0,
    s, hc, band, taper, tol,
):  # pragma: no cover - numba  # fmt: skip
    r"""One SPAD's response to one more carrier, and the covariance of its avalanches with
    its later output, for every step ``u`` of the cycle (``expected.noise``, crosstalk).

    Samples are taken over two cycles (extended index ``e = c n_s + b``, time
    ``s[b] + c n``); row ``u`` holds the samples from the first one in step ``u`` on
    (``first[u] + j``, ``j < R``). Returns ``(G, KB, first, D, nu)``, ``D`` (n,) the
    probability that one more carrier in a step triggers (:math:`D_u` below), ``nu`` (n,)
    the avalanches per step:

    - ``G[u, j]``: :math:`\partial P(X(t) = 1) / \partial R_u`, the change of the level at
      sample ``t`` by one more carrier in step ``u`` (uniform in it). The carrier triggers
      from the state :math:`\pi_u` at the step's start with the cells' and the tail's
      trigger derivatives :math:`w_j = \pi_{u,j}\,\bar g_j\,S_j` (:math:`S_j` the step's
      survival, so :math:`w_j = \partial(1 - S_j)/\partial R\ \pi_{u,j}`):
      :math:`G = D_u\,Q(t; u) - Z(t; u)`, :math:`D_u = \sum_j w_j`, :math:`Q` the level
      after a restart in step ``u`` and :math:`Z` that of the removed survivors
      :math:`w_j` (each propagated by the chain as a sub-probability column, as in
      :func:`term2`). A sample in step ``u`` itself gets the share ``f`` before it of
      the carriers that open a pulse there (:math:`w_j` of the cells low at it).
    - ``KB[u, j]``: :math:`\nu_u\,(Q(t; u) - p_c(t))`, the covariance of an avalanche in
      step ``u`` with the output at a sample in a later step.

    Both columns are stopped once relaxed (within ``tol`` of :math:`1` and :math:`D_u`
    times the unconditional state: the rest is 0) or ``band`` steps on, with
    :func:`_taper` of the lag.
    """
    n = rk.shape[0]
    n_c = u0.shape[0]
    n_tl = tail0.shape[0]
    ns = s.shape[0]
    c0 = np.int64(0)
    us, ts, surv_all, q_all, nu = _stationary(
        rk, cl, ea, ap_rate, ap_rho, ap_cin, tail_kappa, tail_rho, tail_cin, u0, tail0
    )
    first, p_c = _sample_levels(us, ts, surv_all, q_all, s, hc)
    # extended samples of each row: steps u .. u + band (two cycles cover them, band < n)
    r_max = 0
    for u in range(n):
        last = u + band
        cnt = 0
        for e in range(first[u], 2 * ns):
            if int(math.floor(s[e % ns])) + (e // ns) * n > last:
                break
            cnt += 1
        r_max = max(r_max, cnt)
    g_out = np.zeros((n, r_max))
    kb = np.zeros((n, r_max))
    dtrig = np.zeros(n)
    qc = np.zeros((n_c, 1))
    qt = np.zeros((n_tl, 1))
    zc = np.zeros((n_c, 1))
    zt = np.zeros((n_tl, 1))
    for u in range(n):
        sv = surv_all[u]
        for j in range(n_c):
            qc[j, 0] = 0.0
            zc[j, 0] = 0.0
        for j in range(n_tl):
            qt[j, 0] = 0.0
            zt[j, 0] = 0.0
        # the trigger derivatives: the tail's survivors (never high) and each cell's
        g_t = 1.0 - ts[u, 1] * tail_kappa
        zt0 = ts[u, 0] * g_t * (1.0 - q_all[u])
        dsum = zt0
        in_z = 0.0
        for j in range(n_c):
            w = us[u, j] * (1.0 - cl[j]) * sv[j]
            dsum += w
            if j + 1 < n_c:
                zc[j + 1, 0] = w
            else:
                in_z = w
        dtrig[u] = dsum
        # a sample in step u: the carriers before it (share f) that find the output low
        for b in range(first[u], first[u + 1]):
            f = s[b] - u
            v = zt0
            for j in range(n_c):
                hs = min(max(hc - j - f, 0.0), 1.0)
                v += us[u, j] * (1.0 - cl[j]) * sv[j] * (1.0 - hs)
            g_out[u, b - first[u]] = f * v
        if dsum <= 0.0 and nu[u] <= 0.0:
            continue
        # Z's tail: the tail's means, joined by the last cell's share (as _advance)
        tot = zt0 + in_z
        zt[0, 0] = tot
        if tot > 0.0:
            zt[1, 0] = (zt0 * ts[u, 1] + in_z * tail_cin) / tot * tail_rho
            for c in range(ap_rho.shape[0]):
                zt[2 + c, 0] = (zt0 * ts[u, 2 + c] + in_z * ap_cin[c]) / tot * ap_rho[c]
        qc[0, 0] = 1.0  # restarted in step u
        for g in range(u + 1, u + band + 1):
            k = g % n
            cyc = g // n
            wt = _taper(g - u, band, taper)
            for b in range(first[k], first[k + 1]):
                j = cyc * ns + b - first[u]
                fb = s[b] - k
                qv = read_high(qc, qt, c0, surv_all[k], _tail_hazard(rk[k], qt, c0, tail_kappa,
                                                                     ap_rate), fb, hc)  # fmt: skip
                zv = read_high(zc, zt, c0, surv_all[k], _tail_hazard(rk[k], zt, c0, tail_kappa,
                                                                     ap_rate), fb, hc)  # fmt: skip
                g_out[u, j] = (dsum * qv - zv) * wt
                kb[u, j] = nu[u] * (qv - p_c[b]) * wt
            if (g - u) % 4 == 0:
                dq = abs(qt[0, 0] - ts[k, 0]) + abs(qt[0, 0] * qt[1, 0] - ts[k, 0] * ts[k, 1])
                dz = abs(zt[0, 0] - dsum * ts[k, 0]) + abs(
                    zt[0, 0] * zt[1, 0] - dsum * ts[k, 0] * ts[k, 1]
                )
                for j in range(n_c):
                    dq += abs(qc[j, 0] - us[k, j])
                    dz += abs(zc[j, 0] - dsum * us[k, j])
                if dq <= tol and dz <= tol * dsum:
                    break
            surv = surv_all[k]
            hq = _tail_hazard(rk[k], qt, c0, tail_kappa, ap_rate)
            _advance(rk[k], qc, qt, c0, surv, hq, tail_cin, tail_rho, ap_cin, ap_rho, qc)
            hz = _tail_hazard(rk[k], zt, c0, tail_kappa, ap_rate)
            _advance(rk[k], zc, zt, c0, surv, hz, tail_cin, tail_rho, ap_cin, ap_rho, zc)
    return g_out, kb, first, dtrig, nu


@njit(cache=True, nogil=True)
def response_pairs_cov(
    s, n, first, band, taper, src_cls, tgt_cls, prob, kav, kb, g_resp, d, n_lag
):  # pragma: no cover - numba  # fmt: skip
    r"""The crosstalk pairs' covariance to first order in the link: ``M`` (n_s, (2 n_lag + 1)
    n_s), ``M[i, (c + n_lag) n_s + t]`` :math:`= \sum_{a \to b} p_{ab} \sum_u K_a(s_i, u)\,
    G_b(s_t + c n;\ u + d)` (``expected.noise``). ``K_a(s, u)``: ``kav`` (steps from that of
    ``s`` on, :func:`term2`) and ``kb`` (the steps before, :func:`carrier_response`),
    ``g_resp`` the responses ``G``, per class of SPAD (``src_cls``, ``tgt_cls`` per link,
    ``prob`` (n_link, n) its weight by the source's step); ``d`` the crosstalk delay
    [steps], split linearly between two steps."""
    ns = s.shape[0]
    r_max = g_resp.shape[2]
    out = np.zeros((ns, (2 * n_lag + 1) * ns))
    n_cls = g_resp.shape[0]
    n_link = prob.shape[0]
    dk = int(math.floor(d))
    dfr = d - dk
    n_rho = 2 * band + dk + 2
    rho = np.zeros(n_rho)
    for tc in range(n_cls):
        any_link = False
        for li in range(n_link):
            if tgt_cls[li] == tc:
                any_link = True
        if not any_link:
            continue
        for i in range(ns):
            m = int(math.floor(s[i]))
            # rho[l]: the carriers sent to class tc in step m - band + l (cov. with X(s_i))
            for x in range(n_rho):
                rho[x] = 0.0
            for li in range(n_link):
                if tgt_cls[li] != tc:
                    continue
                sc = src_cls[li]
                for x in range(2 * band + 1):
                    u = m - band + x  # the source's avalanche step
                    p = prob[li, u % n]
                    if u >= m:
                        kv = kav[sc, i, u - m]
                    else:
                        up = u % n
                        e = i + ((up - u) // n) * ns  # s_i's extended index seen from step up
                        jj = e - first[up]
                        kv = kb[sc, up, jj] if 0 <= jj < r_max else 0.0
                    if kv == 0.0:
                        continue
                    rho[x + dk] += p * (1.0 - dfr) * kv
                    rho[x + dk + 1] += p * dfr * kv
            for x in range(n_rho):
                w = rho[x]
                if w == 0.0:
                    continue
                v = m - band + x  # the target's carrier step
                vp = v % n
                cv = (v - vp) // n
                base = first[vp]
                for jj in range(r_max):
                    gv = g_resp[tc, vp, jj]
                    if gv == 0.0:
                        continue
                    e = base + jj
                    cyc = e // ns + cv
                    if cyc < -n_lag or cyc > n_lag:
                        continue
                    out[i, (cyc + n_lag) * ns + e % ns] += w * gv
    return out
