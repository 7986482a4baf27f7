"""numba kernels of the SPAD Monte-Carlo (private; see ``detector.monte_carlo``).

Every kernel takes arrays and scalars only and is ``@njit(**spadbase.jit.KERNEL)``
(cached, releasing the GIL, numpy's error model: one set of options for every
kernel); the driver makes the next blocks (:func:`background_batch`,
:func:`jitter_block`) on a helper thread while :func:`advance` runs.

Randomness. The kernels never touch numba's internal generator. Every random
number comes from arrays that the Python driver fills from ``numpy.random``
generators derived from the caller's generator (``detector._streams``; the
values of numpy's SFC64 generators, made by ``detector._sfc64.fill``), one
generator per *stream*, each stream read strictly in order:

- the background + dark arrivals of the whole array, in blocks: per arrival a
  uniform (SPAD, dark or background, afterpulse and crosstalk stages, then the
  jitter of its row) and an exponential (the gap to the previous arrival);
  :func:`background_batch` turns them into one record per arrival. The
  blocks alternate between two generators, so two threads can fill them at
  once.
- ``ux``: uniforms for the other decisions of :func:`advance` (the stages of
  trap releases, crosstalk injections and signal photons, the re-draws after
  a stage says "yes", the trap class);
- ``ex``: exponentials (passive thresholds, trap delays, signal steps);
- ``jz``: jitter offsets (:func:`jitter_block`) for the rows whose arrival
  brought none.

A stream's values do not depend on when or by which thread its blocks are
filled, so a run is bit-identical for a seed whatever the chunking of a stream
and the number of threads.

One uniform serves a chain of decisions: after a Bernoulli test ``u < q`` the
rescaled ``u / q`` (or ``(u - q) / (1 - q)``) is again uniform on [0, 1) and
independent of the outcome (the standard conditional-uniform argument, e.g.
L. Devroye, *Non-Uniform Random Variate Generation*, Springer 1986, ch. 2).
So the variate that picks a background arrival's SPAD (alias table) goes on
to decide dark or background and the afterpulse and eight crosstalk trials
(one comparison against the product of the nine "no" probabilities), and
ends as the jitter quantile. A fresh variate is drawn after each rare "yes",
which keeps more than 40 bits of resolution in every use.

Passive thinning. A carrier a time ``dt`` after the last avalanche triggers
with probability ``g = 1 - exp(-dt / tau_r)`` (``detector.recharge``). With
``W`` a standard exponential variate, ``P(tau_r W <= dt) = g``, so the kernel
compares ``dt`` with the threshold ``tau_r W``: a subtraction and a
comparison per arrival, no exponential function. Beyond ``dt = 38 tau_r``
the carrier triggers for certain and no ``W`` is read (``g`` differs from 1
by ``exp(-38) = 3e-17``, below double precision: ``1 - exp(-y)`` rounds to 1
from ``y = 37.4``); the read is branch-free.

Time is absolute inside :func:`advance` (``cycle * period + t``); the cycle of
an avalanche is that of its true time, and ``t_s`` gets the jitter added.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from spadbase.jit import KERNEL

__all__ = [
    "BATCH_DTYPE",
    "DONE",
    "HEAP_DTYPE",
    "MODEL_NONPARALYZABLE",
    "MODEL_PARALYZABLE",
    "MODEL_PASSIVE",
    "NEED_BATCH",
    "NEED_EX",
    "NEED_HEAP",
    "NEED_JZ",
    "NEED_OUTPUT",
    "NEED_UX",
    "advance",
    "background_batch",
    "build_alias",
    "fold_signal",
    "jitter_block",
    "ndtri",
    "quantiles",
    "source_table",
]

# advance() return codes
DONE = 0
NEED_BATCH = 1
NEED_UX = 2
NEED_EX = 3
NEED_JZ = 4
NEED_OUTPUT = 5
NEED_HEAP = 6

# dead-time model codes (detector.dead_time.DEAD_TIME_MODELS maps names to them)
MODEL_NONPARALYZABLE = 0
MODEL_PARALYZABLE = 1
MODEL_PASSIVE = 2

# Cause codes (must equal detector.events.Cause)
_SIGNAL = 0
_BACKGROUND = 1
_DARK = 2
_AFTERPULSE = 3
_CROSSTALK = 4
_YES = 8  # added to the cause of a background record whose stages said "yes"
_J0_SHIFT = 4  # the first "yes" stage, in the code above _YES

# One background / dark arrival (16 bytes: the records cross from the thread
# that makes them to the one that runs advance): ``t`` its time after the
# start of the block [s]; ``sc`` its SPAD (bits 0-23) and code (bits 24-31:
# the cause, plus _YES if a stage said "yes", and then in bits 28-31 the first
# stage that did); ``x`` the jitter offset of its row [s] (float32: 1e-7 of
# the offset, far below the interpolation error of the quantile tables).
BATCH_DTYPE = np.dtype([("t", "f8"), ("x", "f4"), ("sc", "u4")], align=True)
SPAD_BITS = 24
# A pending carrier (signal photon, trap release, crosstalk injection); g is
# its crosstalk generation.
HEAP_DTYPE = np.dtype([("t", "f8"), ("s", "u4"), ("g", "i4"), ("c", "u1")], align=True)

# Values one advance() iteration may read at most: ux 1 (stages) + 1 (trap
# class) + 8 (re-draws after "yes") = 10; ex 1 (threshold) + 1 (trap delay) +
# 1 (signal step) = 3; jz 1. At the start, one exponential per SPAD (signal).
# Heap slots it may add: 1 + 9.
U_RESERVE = 12
E_RESERVE = 4
HEAP_RESERVE = 12
# Unread values of a ux / ex / jz block that the driver carries into the next
# block's head (>= the reserves).
STREAM_HEAD = 16
N_STAGES = 9  # afterpulse + 8 neighbours
# Passive: beyond this many tau_r after the last avalanche a carrier triggers
# for certain (module notes).
PASSIVE_SURE = 38.0

# Per-SPAD tables, flat with a fixed stride (one base address in the loops).
# Source table of background_batch (SRC_W values per SPAD):
SRC_Q, SRC_INV_Q, SRC_INV_1MQ, SRC_P_DARK, SRC_INV_P_DARK, SRC_INV_P_BG = range(6)
SRC_PRE_ALL = 6  # product of the nine "no" probabilities
SRC_INV_PRE_ALL = 7  # its inverse; SRC_INV_PRE_ALL + 1 holds 1.0
SRC_W = 16
# Stage table of advance (STG_W values per SPAD): prefix products pre[0..9],
# "no" probabilities q[0..8], their inverses inv_q[0..8] (inv_q[9] = 1/pre[9]),
# suffix products suf[0..9].
STG_PRE, STG_Q, STG_INV_Q, STG_SUF = 0, 10, 20, 30
STG_W = 40
# SPAD state, float (SP_W per SPAD) and int (SPI_W per SPAD):
SP_T_LAST, SP_OUT_END, SP_T_RISE, SP_SIG_L = range(4)
SP_W = 4
SPI_OPEN_ROW, SPI_SIG_K = range(2)
SPI_W = 2

# dynamic state: index into st_i (int) and st_f (float)
(
    I_CYCLE,
    I_NOUT,
    I_HEAP,
    I_INIT,
    I_ARRIVALS,
    I_LOST,
    I_EXTENDED,
    I_TRUNCATED,
    I_BPOS,
    I_XPOS,
    I_EPOS,
    I_JPOS,
) = range(12)
N_STATE = 12
F_BASE = 0  # start time of the current background block [s]
N_STATE_F = 1

# Jitter quantile tables: linear interpolation of the exact normal quantile,
# nodes every 1/JIT_SCALE on u in [JIT_LO, 1 - JIT_LO] (the centre) and every
# 1/JIT_TAIL_SCALE on u in [JIT_TAIL_LO, JIT_LO) (the tails, by symmetry);
# AS 241 below JIT_TAIL_LO. Largest interpolation error ~4e-5 (in sigma).
# The tables are flat: node k's quantile at 2k, the step to node k + 1 at 2k + 1.
JIT_LO = 1.0 / 64.0
JIT_SCALE = 4096.0
JIT_N = 3968  # intervals: (1 - 2 JIT_LO) * JIT_SCALE
JIT_TAIL_LO = 1.0 / 4096.0
JIT_TAIL_SCALE = 65536.0
JIT_TAIL_N = 1008  # intervals: (JIT_LO - JIT_TAIL_LO) * JIT_TAIL_SCALE

_ONE_MINUS = 1.0 - 2.0**-53  # largest double below 1
_TINY = 2.0**-1074

# Unsigned index arithmetic: numba adds a negative-index wrap-around to every
# access with a signed index (a Python int constant makes the sum signed), and
# these loops make dozens of accesses per arrival; so the kernels index with
# np.uint64 and use these unsigned twins of the offsets above.
_U1 = np.uint64(1)
_SRC_W = np.uint64(SRC_W)
_SRC_Q = np.uint64(SRC_Q)
_SRC_INV_Q = np.uint64(SRC_INV_Q)
_SRC_INV_1MQ = np.uint64(SRC_INV_1MQ)
_SRC_P_DARK = np.uint64(SRC_P_DARK)
_SRC_INV_P_DARK = np.uint64(SRC_INV_P_DARK)
_SRC_INV_P_BG = np.uint64(SRC_INV_P_BG)
_SRC_PRE_ALL = np.uint64(SRC_PRE_ALL)
_SRC_INV_PRE_ALL = np.uint64(SRC_INV_PRE_ALL)
_STG_W = np.uint64(STG_W)
_SP_W = np.uint64(SP_W)
_SP_T_LAST = np.uint64(SP_T_LAST)
_SP_OUT_END = np.uint64(SP_OUT_END)
_SP_T_RISE = np.uint64(SP_T_RISE)
_SP_SIG_L = np.uint64(SP_SIG_L)
_SPI_W = np.uint64(SPI_W)
_SPI_OPEN_ROW = np.uint64(SPI_OPEN_ROW)
_SPI_SIG_K = np.uint64(SPI_SIG_K)
_NB_W = np.uint64(8)
_SPAD_MASK = np.uint64((1 << SPAD_BITS) - 1)
_SPAD_BITS = np.uint64(SPAD_BITS)
_J0_BITS = np.uint64(_J0_SHIFT)
_U_DARK = np.uint64(_DARK)
_U_BACKGROUND = np.uint64(_BACKGROUND)


@njit(**KERNEL, inline="always")
def _unit(u):  # pragma: no cover - numba
    # GH-less clamp: a rescaled variate may round to exactly 0 or 1, where the
    # inverse CDFs below diverge (probability ~2^-53 per use).
    if u <= 0.0:
        return _TINY
    if u >= 1.0:
        return _ONE_MINUS
    return u


# Wichura's coefficients (his A..F), highest power first, as :func:`_horner` takes them
_AS241_A = (  # central numerator
    2.5090809287301226727e3,
    3.3430575583588128105e4,
    6.7265770927008700853e4,
    4.5921953931549871457e4,
    1.3731693765509461125e4,
    1.9715909503065514427e3,
    1.3314166789178437745e2,
    3.3871328727963666080e0,
)
_AS241_B = (  # central denominator
    5.2264952788528545610e3,
    2.8729085735721942674e4,
    3.9307895800092710610e4,
    2.1213794301586595867e4,
    5.3941960214247511077e3,
    6.8718700749205790830e2,
    4.2313330701600911252e1,
    1.0,
)
_AS241_C = (  # tail numerator, r <= 5
    7.74545014278341407640e-4,
    2.27238449892691845833e-2,
    2.41780725177450611770e-1,
    1.27045825245236838258e0,
    3.64784832476320460504e0,
    5.76949722146069140550e0,
    4.63033784615654529590e0,
    1.42343711074968357734e0,
)
_AS241_D = (  # tail denominator, r <= 5
    1.05075007164441684324e-9,
    5.47593808499534494600e-4,
    1.51986665636164571966e-2,
    1.48103976427480074590e-1,
    6.89767334985100004550e-1,
    1.67638483018380384940e0,
    2.05319162663775882187e0,
    1.0,
)
_AS241_E = (  # far-tail numerator
    2.01033439929228813265e-7,
    2.71155556874348757815e-5,
    1.24266094738807843860e-3,
    2.65321895265761230930e-2,
    2.96560571828504891230e-1,
    1.78482653991729133580e0,
    5.46378491116411436990e0,
    6.65790464350110377720e0,
)
_AS241_F = (  # far-tail denominator
    2.04426310338993978564e-15,
    1.42151175831644588870e-7,
    1.84631831751005468180e-5,
    7.86869131145613259100e-4,
    1.48753612908506148525e-2,
    1.36929880922735805310e-1,
    5.99832206555887937690e-1,
    1.0,
)


@njit(**KERNEL, inline="always")
def _horner(r, c):  # pragma: no cover - numba
    """``c[0] r^(n-1) + ... + c[n-1]`` by Horner's rule, in AS 241's order of operations."""
    v = c[0]
    for k in range(1, len(c)):
        v = v * r + c[k]
    return v


@njit(**KERNEL)
def ndtri(p):  # pragma: no cover - numba
    """Inverse of the standard normal CDF (Wichura's algorithm AS 241, PPND16).

    Relative accuracy about 1e-16 (M. J. Wichura, Appl. Statist. 37 (1988)
    477-484). Written out here because scipy's ``ndtri`` cannot be called
    from a cached numba kernel.
    """
    q = p - 0.5
    if abs(q) <= 0.425:
        r = 0.180625 - q * q
        return q * _horner(r, _AS241_A) / _horner(r, _AS241_B)
    r = p if q < 0.0 else 1.0 - p
    r = math.sqrt(-math.log(r))
    if r <= 5.0:
        r -= 1.6
        val = _horner(r, _AS241_C) / _horner(r, _AS241_D)
    else:
        r -= 5.0
        val = _horner(r, _AS241_E) / _horner(r, _AS241_F)
    return -val if q < 0.0 else val


def build_alias(weights):
    """Walker/Vose alias table of a discrete distribution.

    ``weights`` (K,) are non-negative with sum > 0. Returns ``(q, alias)``: draw
    ``k`` uniform in 0..K-1 and ``f`` uniform in [0, 1); the outcome is ``k``
    if ``f < q[k]`` and ``alias[k]`` otherwise (M. D. Vose, IEEE Trans. Softw.
    Eng. 17 (1991) 972). The arrays are made here, filled by :func:`_alias_into`.
    """
    k_n = weights.shape[0]
    q = np.zeros(k_n)
    alias = np.arange(k_n, dtype=np.int64)
    small = np.empty(k_n, np.int64)
    large = np.empty(k_n, np.int64)
    _alias_into(weights, np.empty(k_n), q, alias, small, large)
    return q, alias


@njit(**KERNEL)
def _alias_into(weights, scaled, q, alias, small, large):  # pragma: no cover - numba
    """:func:`build_alias` into ``q`` (zeros) and ``alias`` (``0..K-1``), with scratch
    ``scaled``, ``small``, ``large``. Allocates nothing and sums in a loop, as
    ``weights.sum()`` does in numba (sequentially from 0): numba's array
    allocations and ``sum`` compiled for this kernel alone (issue 15: the first run)."""
    k_n = weights.shape[0]
    total = 0.0
    for k in range(k_n):
        total += weights[k]
    f = k_n / total
    for k in range(k_n):
        scaled[k] = weights[k] * f
    ns = 0
    nl = 0
    for k in range(k_n):
        if scaled[k] < 1.0:
            small[ns] = k
            ns += 1
        else:
            large[nl] = k
            nl += 1
    while ns > 0 and nl > 0:
        ns -= 1
        s = small[ns]
        g = large[nl - 1]
        q[s] = scaled[s]
        alias[s] = g
        scaled[g] = (scaled[g] + scaled[s]) - 1.0
        if scaled[g] < 1.0:
            nl -= 1
            small[ns] = g
            ns += 1
    for i in range(nl):
        q[large[i]] = 1.0
    for i in range(ns):  # only round-off leftovers
        q[small[i]] = 1.0


@njit(**KERNEL)
def _spad_pieces(
    signal, lo_row, hi_row, row_t0, dt, period, eta, pa, pb, pr, off
):  # pragma: no cover - numba
    """The pieces [pa, pb) of rate pr of rows lo_row:hi_row folded into [0, period), in row
    order, written from index ``off``; returns (count, in time order without overlap)."""
    n_t = signal.shape[1]
    npc = off
    ok = True
    last_end = -np.inf
    for row in range(lo_row, hi_row):
        t0 = row_t0[row]
        w = float(math.floor(t0 / period))  # winding of the row's first bin
        for j in range(n_t):
            r = signal[row, j]
            if not r > 0.0:
                continue
            a0 = t0 + j * dt
            a = a0 - w * period
            while a >= period:  # the grid runs into the next winding
                w += 1.0
                a = a0 - w * period
            while a < 0.0:  # round-off of floor(t0 / period) * period
                w -= 1.0
                a = a0 - w * period
            # the end as the next bin's start: bins of one winding are contiguous
            # exactly (no round-off overlap that would need the sweep)
            b = (t0 + (j + 1) * dt) - w * period
            rr = r * eta
            if a < last_end:
                ok = False
            if b <= period:
                pa[npc] = a
                pb[npc] = b
                pr[npc] = rr
                npc += 1
                last_end = b
            else:  # wraps: the rest of the bin opens the next cycle
                pa[npc] = a
                pb[npc] = period
                pr[npc] = rr
                pa[npc + 1] = 0.0
                pb[npc + 1] = b - period
                pr[npc + 1] = rr
                npc += 2
                ok = False
    return npc - off, ok


@njit(**KERNEL)
def stable_order(keys):  # pragma: no cover - numba
    """``np.argsort(keys, kind="stable")`` for finite keys: a natural merge sort.

    The input's maximal non-decreasing runs are found first, then neighbouring
    runs are merged pairwise until one is left (bottom-up, as a merge sort
    from runs of one, which it equals on input without order). Equal keys keep
    their order (a right-hand element goes first only when strictly smaller),
    so the permutation is the one of numpy's stable sort, element for element:
    a stable sort's permutation is unique. The events of :func:`fold_signal`'s
    sweep are one sorted run per signal row (or winding), so this costs
    ``n log2(runs)`` instead of ``n log2(n)``. Written out because numba's
    ``argsort`` mergesort costs ~2 s of compilation for one short loop's work.
    """
    n = keys.shape[0]
    a = np.empty(n, np.int64)
    for i in range(n):
        a[i] = i
    if n < 2:
        return a
    # run r is a[bounds[r]:bounds[r + 1]] (at most n runs)
    bounds = np.empty(n + 1, np.int64)
    bounds[0] = 0
    n_runs = 0
    for i in range(1, n):
        if keys[i] < keys[i - 1]:
            n_runs += 1
            bounds[n_runs] = i
    n_runs += 1
    bounds[n_runs] = n
    if n_runs <= 1:
        return a
    b = np.empty(n, np.int64)
    while n_runs > 1:
        merged = 0
        for r in range(0, n_runs, 2):
            lo = bounds[r]
            mid = bounds[r + 1]
            hi = bounds[r + 2] if r + 2 <= n_runs else mid
            bounds[merged] = lo  # read above before written: merged <= r / 2
            merged += 1
            i = lo
            j = mid
            k = lo
            while i < mid and j < hi:
                if keys[a[j]] < keys[a[i]]:
                    b[k] = a[j]
                    j += 1
                else:
                    b[k] = a[i]
                    i += 1
                k += 1
            while i < mid:
                b[k] = a[i]
                i += 1
                k += 1
            while j < hi:
                b[k] = a[j]
                j += 1
                k += 1
        bounds[merged] = n
        n_runs = merged
        a, b = b, a
    return a


@njit(**KERNEL)
def fold_signal(signal, row_spad, row_t0, dt, period, eta, n_spad):  # pragma: no cover - numba
    """Fold the per-SPAD signal rate of fine time grids into one laser cycle.

    Row ``r`` of ``signal`` (n_rows, n_t) is a rate on the grid
    ``row_t0[r] + j * dt`` of SPAD ``row_spad[r]`` (non-decreasing: rows
    grouped by SPAD; a SPAD may own several rows, and none). The laser fires
    every ``period``, so a photon at ``t`` of pulse ``k`` arrives at
    ``k * period + t``: the signal is a periodic rate, and a grid that starts
    before 0 or runs past ``period`` wraps around. Returns the detectable rate
    (``eta`` x incident) as non-overlapping pieces sorted by start, per SPAD
    ``i`` the slice ``ptr[i]:ptr[i+1]``; where pieces of a SPAD overlap (several
    rows, or windings of a grid longer than a cycle) their rates add.

    ``(ptr, start, rate, cum, lam)`` with ``cum`` the integrated rate at each
    piece's start (0 for the first piece of a SPAD) and ``lam[i]`` the
    expected detectable signal photons per cycle. The dense flux of one grid
    per SPAD is ``row_spad = arange(n_spad)``, ``row_t0 = t0``.

    Cost: linear in the non-zero bins when a SPAD's pieces come in time order
    without overlap (one row, or rows of separate clusters); a sort of the
    piece edges for a SPAD whose pieces overlap or wrap around the period.
    """
    n_rows, n_t = signal.shape
    row_ptr = np.zeros(n_spad + 1, np.int64)  # rows of SPAD i: row_ptr[i]:row_ptr[i+1]
    for r in range(n_rows):
        row_ptr[row_spad[r] + 1] += 1
    most = 0
    for i in range(n_spad):
        most = max(most, row_ptr[i + 1])
        row_ptr[i + 1] += row_ptr[i]
    width = 2 * n_t * most + 2  # a bin gives one piece, two where it wraps
    pa = np.empty(width)
    pb = np.empty(2 * width)  # the sweep's piece ends: at most two per input piece
    pr = np.empty(width)
    nnz = 0
    for r in range(n_rows):
        for j in range(n_t):
            nnz += signal[r, j] > 0.0
    # A non-zero bin gives at most two pieces (a wrap), and the sweep at most two per
    # input piece. One allocation for the three outputs, which are views into it at
    # staggered offsets: untouched pages of the bound cost nothing, and three separate
    # arrays of one size (same addresses modulo 4 KiB) made the writes ~4x slower.
    cap = 4 * nnz + 2
    big = np.empty(3 * cap + 144)
    start = big[0:cap]
    rate = big[cap + 72 : 2 * cap + 72]
    cum = big[2 * cap + 144 : 3 * cap + 144]
    ptr = np.zeros(n_spad + 1, np.int64)
    lam = np.zeros(n_spad)
    pos = np.int64(0)  # not the literal 0: _spad_pieces compiled once for it (issue 15)
    for i in range(n_spad):
        # straight into the output, the piece ends parked in cum
        npc, ok = _spad_pieces(signal, row_ptr[i], row_ptr[i + 1], row_t0, dt, period, eta,
                               start, cum, rate, pos)  # fmt: skip
        if ok:
            acc = 0.0
            for m in range(pos, pos + npc):
                end = cum[m]
                cum[m] = acc
                acc += rate[m] * (end - start[m])
            lam[i] = acc
            pos += npc
            ptr[i + 1] = pos
            continue
        for m in range(npc):
            pa[m] = start[pos + m]
            pb[m] = cum[pos + m]
            pr[m] = rate[pos + m]
        # Overlapping pieces (rows of one SPAD, windings of a grid longer than a
        # cycle) or a wrap: sweep the +rate / -rate edge events in time order and
        # sum the rates.
        ev_t = np.empty(2 * npc)
        ev_r = np.empty(2 * npc)
        for m in range(npc):
            ev_t[2 * m] = pa[m]
            ev_r[2 * m] = pr[m]
            ev_t[2 * m + 1] = pb[m]
            ev_r[2 * m + 1] = -pr[m]
        order = stable_order(ev_t)
        r_max = 0.0
        for m in range(npc):
            r_max = max(r_max, pr[m])
        level = 0.0
        n_out = 0
        m = 0
        while m < 2 * npc:
            tt = ev_t[order[m]]
            while m < 2 * npc and ev_t[order[m]] == tt:
                level += ev_r[order[m]]
                m += 1
            if m < 2 * npc:
                nxt = ev_t[order[m]]
                # gaps between pieces: the level returns to ~0 (round-off)
                if level > 1e-12 * r_max and nxt > tt:
                    start[pos + n_out] = tt
                    rate[pos + n_out] = level
                    pb[n_out] = nxt  # reuse as the piece end
                    n_out += 1
        # cumulative, with the gaps (zero rate) between pieces skipped
        acc = 0.0
        for m in range(n_out):
            cum[pos + m] = acc
            acc += rate[pos + m] * (pb[m] - start[pos + m])
        lam[i] = acc
        pos += n_out
        ptr[i + 1] = pos
    return ptr, start[:pos], rate[:pos], cum[:pos], lam


@njit(**KERNEL)
def _signal_time(s, lam, sig_ptr, sig_start, sig_rate, sig_cum):  # pragma: no cover - numba
    # Inverse of the integrated signal rate of SPAD s at lam (piecewise linear).
    # j + 1: the first of sig_cum[lo:hi] above lam, as np.searchsorted(..., "right") on
    # the sorted row (a bisection written out: numba's searchsorted and its NaN-ordered
    # comparisons were ~0.4 CPU-s of a first run's compilation, issue 15; lam is finite)
    lo = sig_ptr[s]
    a = lo
    b = sig_ptr[s + 1]
    while a < b:
        mid = (a + b) >> 1
        if sig_cum[mid] <= lam:
            a = mid + 1
        else:
            b = mid
    j = a - 1
    if j < lo:
        j = lo
    return sig_start[j] + (lam - sig_cum[j]) / sig_rate[j]


@njit(**KERNEL, inline="always")
def _next_lambda(k, lam, e, lam_cycle):  # pragma: no cover - numba
    # Step a unit-rate Poisson process in integrated-rate space by e; a cycle
    # holds lam_cycle. Returns (laser-cycle index, position within the cycle).
    x = lam + e
    if x < lam_cycle:
        return k, x
    m = x / lam_cycle
    if m > 1e15:
        return np.int64(2**62), 0.0
    mi = np.int64(math.floor(m))
    x -= mi * lam_cycle
    if x >= lam_cycle:
        x -= lam_cycle
        mi += 1
    if x < 0.0:
        x = 0.0
    return k + mi, x


@njit(**KERNEL, inline="always")
def _quantile(u, jit_zd, jit_tail):  # pragma: no cover - numba
    # standard normal quantile of u: the tables (flat, see JIT_*), AS 241 beyond
    # (float -> int64 -> uint64: x86 converts to unsigned integers slowly)
    xj = (u - JIT_LO) * JIT_SCALE
    if xj >= 0.0 and xj < JIT_N:
        kj = np.int64(xj)
        i = np.uint64(kj + kj)
        return jit_zd[i] + (xj - np.float64(kj)) * jit_zd[i + _U1]
    v = u if u < 0.5 else 1.0 - u
    xt = (v - JIT_TAIL_LO) * JIT_TAIL_SCALE
    if xt >= 0.0 and xt < JIT_TAIL_N:
        kt = np.int64(xt)
        i = np.uint64(kt + kt)
        z = jit_tail[i] + (xt - np.float64(kt)) * jit_tail[i + _U1]
    else:
        z = ndtri(_unit(v))
    return -z if u >= 0.5 else z


@njit(**KERNEL)
def quantiles(u, jit_zd, jit_tail):  # pragma: no cover - numba
    """The kernels' standard normal quantile of every ``u`` (for the tests)."""
    out = np.empty_like(u)
    for i in range(u.shape[0]):
        out[i] = _quantile(u[i], jit_zd, jit_tail)
    return out


@njit(**KERNEL, inline="always")
def _jitter(u, e, sigma, tail_f, inv_tail_f, inv_tail_g, tail_tau, jit_zd, jit_tail):
    # pragma: no cover - numba
    # jitter offset G + B E from one uniform u (B, then the Gaussian quantile)
    # and one exponential e (used only if B = 1)
    d = 0.0
    if tail_f > 0.0:
        if u < tail_f:
            u = u * inv_tail_f
            d = tail_tau * e
        else:
            u = (u - tail_f) * inv_tail_g
    return sigma * _quantile(u, jit_zd, jit_tail) + d


@njit(**KERNEL)
def _inv(x):  # pragma: no cover - numba
    # 1 / x where x > 0, else 0 (the kernels never use those entries)
    return 1.0 / x if x > 0.0 else 0.0


def source_table(background_cps, eta, dcr_cps, stage):
    """The table of :func:`background_batch` for one array (layout ``SRC_*``).

    The carriers of SPAD ``i`` not from the signal come at the rate
    ``eta * background_cps[i] + dcr_cps[i]``, dark with probability
    ``dcr / rate``; ``stage`` is the stage table (layout ``STG_*``). Returns
    ``(src, alias, total)``: the flat table, the alias of every SPAD (Walker /
    Vose, :func:`build_alias`) and the total rate [1/s]. The arrays are made
    here and filled by :func:`_fill_source_table` (a kernel that allocates
    nothing: issue 15).
    """
    n = background_cps.shape[0]
    rates = np.empty(n)
    q = np.zeros(n)
    alias = np.arange(n, dtype=np.int64)
    src = np.zeros(n * SRC_W)
    small = np.empty(n, np.int64)
    large = np.empty(n, np.int64)
    total = _fill_source_table(
        background_cps, eta, dcr_cps, stage, rates, np.empty(n), q, alias, small, large, src
    )
    return src, alias.astype(np.uint32), total


@njit(**KERNEL)
def _fill_source_table(
    background_cps, eta, dcr_cps, stage, rates, scaled, q, alias, small, large, src
):  # pragma: no cover - numba
    """:func:`source_table` into its arrays (``q`` zeros, ``alias`` ``0..n-1``, ``src``
    zeros; ``rates``, ``scaled``, ``small``, ``large`` scratch); returns the total rate."""
    n = background_cps.shape[0]
    total = 0.0
    for i in range(n):
        rates[i] = eta * background_cps[i] + dcr_cps[i]
        total += rates[i]  # as rates.sum(): in order from 0
    if total > 0.0:
        _alias_into(rates, scaled, q, alias, small, large)
    else:
        for i in range(n):
            q[i] = 1.0
    for i in range(n):
        b = i * SRC_W
        p_dark = dcr_cps[i] / rates[i] if rates[i] > 0.0 else 0.0
        src[b + SRC_Q] = q[i]
        src[b + SRC_INV_Q] = _inv(q[i])
        src[b + SRC_INV_1MQ] = _inv(1.0 - q[i])
        src[b + SRC_P_DARK] = p_dark
        src[b + SRC_INV_P_DARK] = _inv(p_dark)
        src[b + SRC_INV_P_BG] = _inv(1.0 - p_dark)
        src[b + SRC_PRE_ALL] = stage[i * STG_W + STG_PRE + N_STAGES]
        src[b + SRC_INV_PRE_ALL] = stage[i * STG_W + STG_INV_Q + N_STAGES]
        src[b + SRC_INV_PRE_ALL + 1] = 1.0
    return total


@njit(**KERNEL)
def background_batch(  # pragma: no cover - numba
    ua,
    ea,
    et,
    inv_rate,
    sigma,
    tail_f,
    tail_tau,
    src,
    src_alias,
    stage,
    jit_zd,
    jit_tail,
    rem,
    batch,
):
    """One block of the background + dark stream of the whole array.

    Arrival ``k`` comes ``ea[k] / rate`` after arrival ``k - 1`` (``t = 0``
    at the start of the block); the uniform ``ua[k]`` picks its SPAD (alias
    table ``src``, ``src_alias``), dark or background, and whether any of the
    nine afterpulse / crosstalk stages says "yes" (then the record gets the
    first such stage, from the stage table ``stage``, and :func:`advance`
    decides the others with fresh uniforms); otherwise the rescaled uniform
    (kept in the scratch ``rem``) becomes the jitter offset of the row (with
    ``et[k]`` for the tail; ``et`` is read only if ``tail_f > 0``). Fills
    ``batch`` (BATCH_DTYPE) and returns the time of its last arrival [s].
    """
    n_spad = src_alias.shape[0]
    nsf = np.float64(n_spad)
    top = n_spad - 1
    t = 0.0
    for k in range(batch.shape[0]):
        t = t + ea[k] * inv_rate
        x = ua[k] * nsf
        s = min(np.int64(x), top)
        f = x - s
        b = np.uint64(s) * _SRC_W
        qk = src[b + _SRC_Q]
        if f < qk:
            u = f * src[b + _SRC_INV_Q]
        else:
            u = (f - qk) * src[b + _SRC_INV_1MQ]
            s = src_alias[np.uint64(s)]
            b = np.uint64(s) * _SRC_W
        # dark or background: both rescalings, then a select (cheaper than the
        # branch, although the branch is rarely mispredicted)
        pd = src[b + _SRC_P_DARK]
        dark = u < pd
        u_dark = u * src[b + _SRC_INV_P_DARK]
        u_bg = (u - pd) * src[b + _SRC_INV_P_BG]
        u = u_dark if dark else u_bg
        cause = _U_DARK if dark else _U_BACKGROUND
        # no branch on the stage outcome (unpredictable at ~10 %): "yes" keeps u
        # (multiplier 1), "no" rescales it by 1 / prod(q) for the jitter
        yes = np.uint64(u >= src[b + _SRC_PRE_ALL])
        r = batch[k]
        r["t"] = t
        r["sc"] = np.uint64(s) | ((cause + np.uint64(_YES) * yes) << _SPAD_BITS)
        rem[k] = u * src[b + _SRC_INV_PRE_ALL + yes]
    # second pass (as a branch of the first it costs more): the first "yes"
    # stage of those records, the jitter of the others
    jitter = sigma > 0.0 or tail_f > 0.0
    inv_tail_f = 1.0 / tail_f if tail_f > 0.0 else 0.0
    inv_tail_g = 1.0 / (1.0 - tail_f) if tail_f < 1.0 else 0.0
    for k in range(batch.shape[0]):
        r = batch[k]
        sc = np.uint64(r["sc"])
        if (sc >> _SPAD_BITS) >= _YES:
            # stage j says yes for u in [pre[j+1], pre[j]) (prefix products of
            # the "no" probabilities, decreasing); u >= pre[9] here, so the first
            # "yes" is the count of pre[1..9] above u (no loop to mispredict)
            u = rem[k]
            b = (sc & _SPAD_MASK) * _STG_W + np.uint64(STG_PRE)
            j0 = np.uint64(0)
            for j in range(1, N_STAGES + 1):
                j0 += np.uint64(u < stage[b + np.uint64(j)])
            r["sc"] = sc | (j0 << (_SPAD_BITS + _J0_BITS))
        elif jitter:
            e = et[k] if tail_f > 0.0 else 0.0
            r["x"] = _jitter(rem[k], e, sigma, tail_f, inv_tail_f, inv_tail_g, tail_tau, jit_zd,
                             jit_tail)  # fmt: skip
        else:
            r["x"] = 0.0
    return t


@njit(**KERNEL)
def jitter_block(uj, ej, sigma, tail_f, tail_tau, jit_zd, jit_tail, out):  # pragma: no cover
    """Jitter offsets G + B E [s] into ``out``, from the uniforms ``uj`` (and
    the exponentials ``ej``, read only if ``tail_f > 0``)."""
    inv_tail_f = 1.0 / tail_f if tail_f > 0.0 else 0.0
    inv_tail_g = 1.0 / (1.0 - tail_f) if tail_f < 1.0 else 0.0
    for r in range(out.shape[0]):
        e = ej[r] if tail_f > 0.0 else 0.0
        out[r] = _jitter(uj[r], e, sigma, tail_f, inv_tail_f, inv_tail_g, tail_tau, jit_zd,
                         jit_tail)  # fmt: skip


@njit(**KERNEL, inline="always")
def _heap_put(heap, i, t, s, c, g):  # pragma: no cover - numba
    """Write a carrier (time, SPAD, cause, generation) into slot ``i`` of the heap."""
    h = heap[np.uint64(i)]
    h["t"] = t
    h["s"] = s
    h["c"] = c
    h["g"] = g


@njit(**KERNEL, inline="always")
def _heap_push(heap, hn, tt, s, c, g):  # pragma: no cover - numba
    """Sift one carrier (time ``tt``, SPAD, cause, generation) into the binary min-heap
    of size ``hn`` (by time); the new size. Inlined: no call in the hot loop."""
    i = hn
    while i > 0:
        parent = (i - 1) >> 1
        if heap[np.uint64(parent)]["t"] <= tt:
            break
        heap[np.uint64(i)] = heap[np.uint64(parent)]
        i = parent
    _heap_put(heap, i, tt, s, c, g)
    return hn + 1


@njit(**KERNEL, inline="always")
def _push_pending(heap, hn, npend, pend_t, pend_s, pend_c, pend_g):  # pragma: no cover - numba
    """Sift the ``npend`` pending carriers into the binary min-heap (by time); new size."""
    for m in range(npend):
        hn = _heap_push(heap, hn, pend_t[m], pend_s[m], pend_c[m], pend_g[m])
    return hn


@njit(**KERNEL, inline="always")
def _first_yes(stage, s, xv):  # pragma: no cover - numba
    """The first afterpulse / crosstalk stage of SPAD ``s`` that the uniform ``xv``
    says "yes" to (the count of the prefix products pre[1..9] above it: no loop to
    mispredict), -1 for none."""
    b = s * _STG_W + np.uint64(STG_PRE)
    j0 = 0
    for j in range(1, N_STAGES + 1):
        j0 += np.int64(xv < stage[b + np.uint64(j)])
    return -1 if j0 == N_STAGES else j0


@njit(**KERNEL)
def advance(  # noqa: C901 - one hot loop, kept in one piece for speed
    stop_cycle,
    par,
    st_i,
    st_f,
    batch,
    ux,
    ex,
    jz,
    sig_lam,
    sig_ptr,
    sig_start,
    sig_rate,
    sig_cum,
    nb,
    stage,
    trap_tau,
    trap_cw,
    sp,
    spi,
    heap,
    out,
):  # pragma: no cover - numba
    """Simulate the free-running SPAD array up to the time ``stop_cycle * period``.

    Resumable: all state lives in the arrays, so the driver can return here
    after handing over the next block of a stream, growing ``out`` or the
    heap (the ``NEED_*`` codes). Returns ``DONE`` when every arrival before
    the stop time has been processed.

    Arrivals come from two sources merged in time order across the whole
    array: the background + dark records of :func:`background_batch` (times
    relative to ``st_f[F_BASE]``), and a binary heap of pending signal photons
    (one periodic inhomogeneous stream per SPAD, stepped in integrated-rate
    space), trap releases and crosstalk injections, whose
    decisions use ``ux``. Each arrival meets the dead-time model of its SPAD
    (passive thresholds from ``ex``); every row gets its jitter (from its
    record, or the next offset of ``jz``) and is inserted in (cycle, t_s)
    order as it is written.

    A prompt crosstalk carrier (``crosstalk_delay_s = 0``) arrives at the time
    of the avalanche that made it, so it is the heap's minimum as soon as it is
    pushed. When it is strictly earlier than everything else in the heap and
    than the next background record, the push and the pop that follows it
    leave the heap exactly as it was (every comparison on the sift paths is
    strict), so the kernel skips both and takes the carrier directly: the same
    arrivals in the same order, bit for bit (tests/detector/test_prompt_crosstalk.py),
    for a fifth of the kernel's time at Table II's crosstalk (two sifts of
    ``log2(heap size)`` levels, ~9 with a pending signal photon per SPAD of the
    automotive column, saved per crosstalk carrier). Simultaneous carriers (a
    cascade, several neighbours) go through the heap as before.

    Performance notes: the loop calls no helper that takes an array (the heap
    helpers are ``inline="always"``, inlined in numba's IR), because numba
    reference-counts the array arguments of every call; per-SPAD tables are flat
    with a fixed stride and indexed with unsigned integers (no negative-index
    wrap-around); the resources are checked once per ``budget`` iterations.
    """
    # parameters by name (detector.effects.kernel_record: one row of the registered fields)
    period = par[0]["period_s"]
    dead = par[0]["dead_time_s"]
    pulse = par[0]["pulse_width_s"]
    tau_r = par[0]["recharge_tau_s"]
    xt_delay = par[0]["crosstalk_delay_s"]
    model = par[0]["model"]
    max_gen = par[0]["max_generations"]
    n_cyc = par[0]["n_cycles"]
    n_spad = sig_lam.shape[0]
    n_trap = trap_tau.shape[0]
    b_len = batch.shape[0]
    x_len = ux.shape[0]
    e_len = ex.shape[0]
    j_len = jz.shape[0]
    cap_o = out.shape[0]
    cap_h = heap.shape[0]
    fixed = pulse > 0.0
    width0 = pulse if fixed else dead
    track = (model != MODEL_NONPARALYZABLE) and not fixed
    passive = model == MODEL_PASSIVE
    prompt = xt_delay == 0.0  # crosstalk carriers arrive at the avalanche's own time
    tq = 0.0
    q = 0
    sure = PASSIVE_SURE * tau_r
    inf = np.inf
    t_stop = stop_cycle * period
    # heap insertions of one iteration, flushed at the top of the next
    pend_t = np.empty(HEAP_RESERVE)
    pend_s = np.empty(HEAP_RESERVE, np.uint32)
    pend_c = np.empty(HEAP_RESERVE, np.uint8)
    pend_g = np.empty(HEAP_RESERVE, np.int32)
    npend = 0

    c = st_i[I_CYCLE]
    n_out = st_i[I_NOUT]
    hn = st_i[I_HEAP]
    n_arr = st_i[I_ARRIVALS]
    n_lost = st_i[I_LOST]
    n_ext = st_i[I_EXTENDED]
    n_trunc = st_i[I_TRUNCATED]
    bpos = st_i[I_BPOS]
    xpos = st_i[I_XPOS]
    epos = st_i[I_EPOS]
    jpos = st_i[I_JPOS]
    base = st_f[F_BASE]

    if st_i[I_INIT] == 0:
        if epos + n_spad + E_RESERVE > e_len:
            return NEED_EX
        if hn + n_spad + HEAP_RESERVE > cap_h:
            return NEED_HEAP
        for i in range(n_spad):
            if sig_lam[i] > 0.0:
                k, lam = _next_lambda(np.int64(0), 0.0, ex[np.uint64(epos)], sig_lam[i])
                epos += 1
                spi[np.uint64(i) * _SPI_W + _SPI_SIG_K] = k
                sp[np.uint64(i) * _SP_W + _SP_SIG_L] = lam
                if k < n_cyc:
                    tt = k * period + _signal_time(i, lam, sig_ptr, sig_start, sig_rate, sig_cum)
                    hn = _heap_push(heap, hn, tt, i, _SIGNAL, 0)
        st_i[I_INIT] = 1
    t_c0 = c * period
    t_c1 = (c + 1) * period
    # key of the last row, kept in registers (reading it back from the packed
    # 29-byte rows stalls store forwarding)
    if n_out > 0:
        last_c = out[np.uint64(n_out - 1)]["cycle"]
        last_t = out[np.uint64(n_out - 1)]["t_s"]
    else:
        last_c = np.int64(-1)
        last_t = 0.0
    status = DONE
    stop = False

    while not stop:
        # --- flush the heap insertions of the last iteration (as in the loop) --
        hn = _push_pending(heap, hn, npend, pend_t, pend_s, pend_c, pend_g)
        npend = 0
        # resources: an iteration needs at most the reserves, so `budget`
        # iterations are safe; the values read do not depend on where the
        # driver hands over the next block of a stream
        if bpos >= b_len:
            status = NEED_BATCH
            break
        if xpos + U_RESERVE > x_len:
            status = NEED_UX
            break
        if epos + E_RESERVE > e_len:
            status = NEED_EX
            break
        if jpos >= j_len:
            status = NEED_JZ
            break
        if n_out >= cap_o:
            status = NEED_OUTPUT
            break
        if hn + HEAP_RESERVE > cap_h:
            status = NEED_HEAP
            break
        budget = min(
            b_len - bpos,
            (x_len - xpos) // U_RESERVE,
            (e_len - epos) // E_RESERVE,
            j_len - jpos,
            cap_o - n_out,
            (cap_h - hn) // HEAP_RESERVE,
        )
        for _ in range(budget):
            # --- flush the heap insertions of the last iteration --------------
            # A prompt crosstalk carrier (the last insertion, at the time of the
            # avalanche that made it) that is earlier than everything in the heap
            # (so also the only one of that time) and than the next record would be
            # pushed and popped straight away; it is taken directly instead (the
            # docstring: the heap is left exactly as that push and pop would leave it).
            direct = False
            if prompt and npend > 0 and pend_c[npend - 1] == _CROSSTALK:
                npend -= 1
                hn = _push_pending(heap, hn, npend, pend_t, pend_s, pend_c, pend_g)
                tq = pend_t[npend]
                direct = (
                    (hn == 0 or heap[0]["t"] > tq)
                    and base + batch[np.uint64(bpos)]["t"] > tq
                    and tq < t_stop
                )
                q = npend
                if not direct:
                    hn = _heap_push(heap, hn, tq, pend_s[q], _CROSSTALK, pend_g[q])
            else:
                hn = _push_pending(heap, hn, npend, pend_t, pend_s, pend_c, pend_g)
            npend = 0

            # --- next arrival ---------------------------------------------------
            if direct:  # the lone prompt crosstalk carrier (above)
                t = tq
                s = np.uint64(pend_s[q])
                cause = _CROSSTALK
                gen = np.int64(pend_g[q])
                xv = ux[np.uint64(xpos)]
                xpos += 1
                own_jit = False
                j0 = _first_yes(stage, s, xv)
            else:
                th = heap[0]["t"] if hn > 0 else inf
                rec = batch[np.uint64(bpos)]
                t = base + rec["t"]
                if t <= th:
                    if t >= t_stop:
                        stop = True
                        break
                    # a background / dark record: SPAD, cause, stages and jitter decided
                    sc = np.uint64(rec["sc"])
                    s = sc & _SPAD_MASK
                    code = np.int64(sc >> _SPAD_BITS)
                    xv = np.float64(rec["x"])
                    bpos += 1
                    gen = 0
                    cause = code & 7
                    own_jit = (code & _YES) == 0
                    j0 = -1 if own_jit else code >> _J0_SHIFT
                else:
                    t = th
                    if t >= t_stop:
                        stop = True
                        break
                    root = heap[0]
                    s = np.uint64(root["s"])
                    cause = root["c"]
                    gen = np.int64(root["g"])
                    # pop the root
                    hn -= 1
                    if hn > 0:
                        last = heap[np.uint64(hn)]
                        lt = last["t"]
                        ls = last["s"]
                        lc = last["c"]
                        lg = last["g"]
                        i = 0
                        while True:
                            child = 2 * i + 1
                            if child >= hn:
                                break
                            if child + 1 < hn and (
                                heap[np.uint64(child + 1)]["t"] < heap[np.uint64(child)]["t"]
                            ):
                                child += 1
                            if heap[np.uint64(child)]["t"] >= lt:
                                break
                            heap[np.uint64(i)] = heap[np.uint64(child)]
                            i = child
                        _heap_put(heap, i, lt, ls, lc, lg)
                    if cause == _SIGNAL:
                        # the next signal photon of this SPAD, in integrated-rate space
                        ki = s * _SPI_W + _SPI_SIG_K
                        kf = s * _SP_W + _SP_SIG_L
                        k, lam = _next_lambda(spi[ki], sp[kf], ex[np.uint64(epos)], sig_lam[s])
                        epos += 1
                        spi[ki] = k
                        sp[kf] = lam
                        if k < n_cyc:
                            lo = sig_ptr[s]
                            hi = sig_ptr[s + _U1] - 1
                            while lo < hi:
                                mid = (lo + hi + 1) >> 1
                                if sig_cum[mid] <= lam:
                                    lo = mid
                                else:
                                    hi = mid - 1
                            dl = (lam - sig_cum[lo]) / sig_rate[lo]
                            pend_t[npend] = k * period + sig_start[lo] + dl
                            pend_s[npend] = s
                            pend_c[npend] = _SIGNAL
                            pend_g[npend] = 0
                            npend += 1
                    # one uniform for the stages: the first "yes" is the count of
                    # pre[1..9] above it, none if that is 9 (no loop to mispredict)
                    xv = ux[np.uint64(xpos)]
                    xpos += 1
                    own_jit = False
                    j0 = _first_yes(stage, s, xv)
            while t >= t_c1:
                c += 1
                t_c0 = t_c1
                t_c1 = (c + 1) * period
            n_arr += 1

            # --- the arrival rule of the dead-time model -----------------------
            bs = s * _SP_W
            hidden = False
            if passive:
                # triggers with probability 1 - exp(-dt / tau_r), dt = t - t_last:
                # iff dt >= tau_r W; for certain beyond `sure`, where no W is read
                # (module notes; branch-free, the outcome is hard to predict)
                dt = t - sp[bs + _SP_T_LAST]
                w = tau_r * ex[np.uint64(epos)]
                epos += np.int64(dt < sure)
                if dt < min(w, sure):
                    n_lost += 1
                    continue
                if t < sp[bs + _SP_OUT_END]:
                    # re-trigger before the comparator switched back: no new edge
                    hidden = True
                    n_ext += 1
            elif model == MODEL_NONPARALYZABLE:
                if t < sp[bs + _SP_T_LAST] + dead:
                    n_lost += 1
                    continue
            else:
                if t < sp[bs + _SP_OUT_END]:
                    # paralyzable: restarts the dead time, no avalanche of its own
                    sp[bs + _SP_OUT_END] = t + dead
                    n_ext += 1
                    if track:
                        orow = spi[s * _SPI_W + _SPI_OPEN_ROW]
                        if orow >= 0:
                            out[np.uint64(orow)]["pulse_width_s"] = t + dead - sp[bs + _SP_T_RISE]
                    continue
            sp[bs + _SP_T_LAST] = t
            sp[bs + _SP_OUT_END] = t + dead
            if hidden and track:
                orow = spi[s * _SPI_W + _SPI_OPEN_ROW]
                if orow >= 0:
                    out[np.uint64(orow)]["pulse_width_s"] = t + dead - sp[bs + _SP_T_RISE]

            # --- act on the stage decisions: stage 0 = trap, j >= 1 = neighbour
            # j-1; the stages after a "yes" are decided with a fresh variate,
            # first against their joint "no" -------------------------------------
            if j0 >= 0:
                b = s * _STG_W
                j = j0
                while True:
                    if j == 0:
                        i_tr = 0
                        if n_trap > 1:
                            wt = ux[np.uint64(xpos)]
                            xpos += 1
                            while i_tr < n_trap - 1 and wt >= trap_cw[i_tr]:
                                i_tr += 1
                        pend_t[npend] = t + trap_tau[i_tr] * ex[np.uint64(epos)]
                        epos += 1
                        pend_s[npend] = s
                        pend_c[npend] = _AFTERPULSE
                        pend_g[npend] = 0
                        npend += 1
                    elif gen < max_gen:
                        pend_t[npend] = t + xt_delay
                        pend_s[npend] = nb[s * _NB_W + np.uint64(j - 1)]
                        pend_c[npend] = _CROSSTALK
                        pend_g[npend] = gen + 1
                        npend += 1
                    else:
                        n_trunc += 1
                    j += 1
                    if j >= N_STAGES:
                        break
                    u = ux[np.uint64(xpos)]
                    xpos += 1
                    if u < stage[b + np.uint64(STG_SUF + j)]:
                        break
                    while j < N_STAGES and u < stage[b + np.uint64(STG_Q + j)]:
                        u = u * stage[b + np.uint64(STG_INV_Q + j)]
                        j += 1
                    if j >= N_STAGES:
                        break
            if hidden:
                continue

            # --- the output row, inserted in (cycle, t_s) order -----------------
            if not own_jit:
                xv = jz[np.uint64(jpos)]
                jpos += 1
            ts = t - t_c0 + xv
            p = n_out
            if last_c == c and last_t > ts:
                # the jitter moved it before earlier rows of its cycle: shift them
                while p > 0:
                    prev = out[np.uint64(p - 1)]
                    if prev["cycle"] != c or not prev["t_s"] > ts:
                        break
                    out[np.uint64(p)] = prev
                    if track:
                        sq = np.uint64(out[np.uint64(p)]["spad"]) * _SPI_W + _SPI_OPEN_ROW
                        if spi[sq] == p - 1:
                            spi[sq] = p
                    p -= 1
            else:
                last_c = c
                last_t = ts
            row = out[np.uint64(p)]
            row["cycle"] = c
            row["spad"] = s
            row["t_s"] = ts
            row["cause"] = cause
            row["pulse_width_s"] = width0
            if track:
                spi[s * _SPI_W + _SPI_OPEN_ROW] = p
                sp[bs + _SP_T_RISE] = t
            n_out += 1

    st_i[I_CYCLE] = c
    st_i[I_NOUT] = n_out
    st_i[I_HEAP] = hn
    st_i[I_ARRIVALS] = n_arr
    st_i[I_LOST] = n_lost
    st_i[I_EXTENDED] = n_ext
    st_i[I_TRUNCATED] = n_trunc
    st_i[I_BPOS] = bpos
    st_i[I_XPOS] = xpos
    st_i[I_EPOS] = epos
    st_i[I_JPOS] = jpos
    return status
