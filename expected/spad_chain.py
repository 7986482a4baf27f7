r"""The per-SPAD model: a Markov chain in the time since the last avalanche, periodic steady state.

A SPAD of the Monte-Carlo (docs/detector.md, 3.3-3.5) is, between avalanches,
fully described by its *age* :math:`a` (time since its last avalanche) and
whether a trap is pending. Carriers arrive as a Poisson process of rate
:math:`r(t)` (``expected.rates``) and trigger with the relative probability
:math:`g(a)`; every avalanche restarts the age. The three dead-time models are
three choices of :math:`g` and of which avalanches are output rising edges
(``h`` the time the output stays high, :math:`t_d` unless ``pulse_width_s`` is
set):

- non-paralyzable: :math:`g = [a \ge t_d]` (Knoll ch. 4); every avalanche
  is a rising edge; high while :math:`a < h`.
- paralyzable: :math:`g = 1`, a carrier in the dead time restarts it; an
  arrival at :math:`a \ge t_d` is a rising edge; high while :math:`a < t_d`.
- passive: :math:`g = 1 - e^{-a/\tau_r}` (``detector.recharge``); an avalanche
  at :math:`a \ge t_d` is a rising edge; high while :math:`a < t_d`.

This is the age-structured (McKendrick-von Foerster) form of the renewal
process the count-rate formulas of ``detector.dead_time`` rest on (Cox,
*Renewal Theory*, 1962, ch. 7; Müller, Nucl. Instrum. Methods 112, 47 (1973)
for dead-time renewal processes): the density :math:`n(t, a)` obeys
:math:`\partial_t n + \partial_a n = -r(t) g(a) n`, with the avalanche rate
:math:`\nu(t) = \int r(t) g(a) n(t, a)\,da` re-entering at :math:`a = 0`.

Discretisation (``expected._kernels``): ages and time advance together in
steps :math:`\Delta = T/n` (a whole number of steps per period), cell
:math:`j` holds the ages :math:`[j\Delta, (j+1)\Delta)`. During one step a
cell's ages sweep :math:`[j\Delta, (j+2)\Delta)` with a triangular weight, so
the chain uses :math:`\bar g_j = \int \Lambda(s)\, g(j\Delta + s)\, ds` and
the share :math:`e_j` of those avalanches at ages :math:`\ge h` (rising
edges), which makes the dead-time edges second-order accurate in
:math:`\Delta`. A cell survives the step with probability
:math:`\exp(-R_k \bar g_j)`, :math:`R_k = \int_{\rm step} r`: exact for the
Poisson carriers, the step enters only through :math:`\bar g_j`.

Ages beyond :math:`n_c \Delta` (:math:`t_d + 2\Delta` for the two ideal
models, where :math:`g = 1` exactly; :math:`t_d + K\tau_r` for the passive
recharge) form one tail state. For the passive model it carries the mean
:math:`\bar c` of :math:`e^{-a/\tau_r}` and triggers with
:math:`1 - \bar c`: a first-moment closure whose error is of order
:math:`R^2\,\mathrm{Var}(c) \le R^2 e^{-2K}`; ``K = 1.5`` by default
(:math:`e^{-1.5}(1-\theta) = 11\,\%` at the tail's start; the count rate
under constant light is then within 1e-4 of ``detector.dead_time.passive_rate``
from 1.8e6 to 1e8 carriers/s at 250 ps steps: 3.4e-5 with ``K = 2``, 2.7e-5
with ``K = 3``, 3e-4 with ``K = 1``; each 0.5 adds ~29 cells).

Afterpulsing (docs/detector.md 3.5; Cova et al. 1991): an avalanche fills a
trap of class :math:`c` with probability :math:`P_{ap} w_c`, released after an
exponential delay of mean :math:`\tau_c`; the release is a carrier that meets
:math:`g(a)` like any other (lost in the dead time, thinned during the
recharge; in the paralyzable model it restarts the dead time). To first order
in :math:`P_{ap}` the release of the last avalanche's trap is an extra,
age-dependent hazard :math:`g(a)\,P_{ap} \sum_c w_c e^{-a/\tau_c}/\tau_c`
(the tail carries the mean :math:`e^{-a/\tau_c}` per class). A trap still
pending when the SPAD avalanches again keeps its release time in the
Monte-Carlo; the chain gets those releases back as Poisson carriers, the
expected releases of all traps minus those of the last avalanche's
(:func:`pending_trap_carriers`, solved to the fixed point with the chain:
:func:`with_pending_traps`). Without them the afterpulse tail of a 100 ns trap
under a return every 83 ns is 20 % low (``tests/expected``), and calibration
fitted probabilities 1.2-1.6 times the truth. Left out, all of order
:math:`P_{ap}` times a probability: the correlation of those older releases
with the SPAD's present age, a trap emptied by a release that did not
trigger (its density is not renormalised), and, for the paralyzable model,
that restarts fill no trap of their own.

Periodic steady state: the one-cycle map is iterated from "armed" until no
state entry moves by more than ``tol`` (the SPADs run freely across cycles,
as in the Monte-Carlo). Its convergence is fast because a cycle ends in a
state that depends on its start only through the SPADs that did not
avalanche in it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from detector.params import SpadParams
from detector.recharge import excess_bias_fraction, relative_pdp
from expected import _kernels
from spadbase.errors import ParameterError

__all__ = [
    "ChainTables",
    "SpadSolution",
    "chain_tables",
    "first_edge_survival",
    "fixed_pulse_high",
    "fixed_width",
    "initial_state",
    "pending_trap_carriers",
    "solve_spad",
    "with_pending_traps",
]

_QUAD = 2048  # quadrature points per triangle half (g has a jump at t_d for non-paralyzable)


@dataclass(frozen=True, eq=False)
class ChainTables:
    r"""Per-cell tables of the chain for one SpadParams and step (see module notes).

    Attributes
    ----------
    dt_s : float
        Step :math:`\Delta` [s].
    high_s : float
        Time the output stays high after an avalanche (``h``) [s].
    gl : (n_cells,) float
        Step-averaged relative trigger probability of light and dark carriers [-].
    ea, ef, hf : (n_cells,) float
        Probability that no trap release triggers in the step, rising-edge share
        of the cell's avalanches, weight of the cell in the output level at an instant
        (:func:`high_weights`) [-].
    ap_rate, ap_rho, ap_cin : (n_traps,) float
        Tail: release probability per step per unit mean exp(-a/tau_c), its decay
        per step, its value for mass entering the tail [-].
    tail_kappa, tail_rho, tail_cin : float
        Passive tail: step mean of exp(-s/tau_r), its decay per step, and the
        mean exp(-a/tau_r) of mass entering the tail (0 for the ideal models).
    paralyzable : bool
    fixed_width : bool
        The output is a pulse of ``high_s`` after each rising edge (passive, paralyzable
        with ``pulse_width_s > 0``): the chain's cell read-out of the level does not
        apply, the level is :func:`fixed_pulse_high` of the edges (``hf`` its weights).
    """

    dt_s: float
    high_s: float
    gl: np.ndarray
    ea: np.ndarray
    ef: np.ndarray
    hf: np.ndarray
    ap_rate: np.ndarray
    ap_rho: np.ndarray
    ap_cin: np.ndarray
    tail_kappa: float
    tail_rho: float
    tail_cin: float
    paralyzable: bool
    fixed_width: bool = False

    @property
    def n_cells(self) -> int:
        return int(self.gl.shape[0])

    @cached_property
    def cl(self) -> np.ndarray:
        """1 - gl [-]."""
        return np.ascontiguousarray(1.0 - self.gl)

    @cached_property
    def trap_values(self) -> tuple[np.ndarray, np.ndarray]:
        """(n_traps, n_cells) step mean of exp(-age/tau_c) per cell, and (n_traps,) kappa_c
        = (1 - exp(-delta_c)) / delta_c, delta_c = dt / tau_c [-]."""
        delta = -np.log(self.ap_rho)
        kappa = -np.expm1(-delta) / delta
        v = np.exp(-np.outer(delta, np.arange(self.n_cells))) * kappa[:, None]
        return np.ascontiguousarray(v), np.ascontiguousarray(kappa)


def output_high_s(spad: SpadParams) -> float:
    """Time the output stays high after a lone avalanche, ``h`` [s].

    Raises
    ------
    ParameterError
        For ``pulse_width_s`` longer than the dead time with the paralyzable or passive
        model (the output then follows the last rising edge, and a rising edge can come
        while the previous pulse is still high: a second age the chain does not carry).
    """
    if spad.pulse_width_s > 0.0:
        if spad.dead_time_model != "nonparalyzable" and spad.pulse_width_s > spad.dead_time_s:
            raise ParameterError(
                "spad.pulse_width_s",
                spad.pulse_width_s,
                reason=f"> dead_time_s = {spad.dead_time_s:g} is modelled for "
                "dead_time_model = 'nonparalyzable' only",
            )
        return spad.pulse_width_s
    return spad.dead_time_s


def fixed_width(spad: SpadParams) -> bool:
    """Whether the output is a pulse of fixed width ``pulse_width_s`` after each rising edge
    that the age since the last avalanche does not follow (passive and paralyzable models
    with ``pulse_width_s > 0``; :func:`fixed_pulse_high`)."""
    return spad.pulse_width_s > 0.0 and spad.dead_time_model != "nonparalyzable"


def high_weights(h_s: float, dt_s: float, n_cells: int) -> np.ndarray:
    r"""(n_cells,) the chain's read-out of the output level: at a step's start
    :math:`P(\text{high}) = \sum_j \mathrm{hf}_j\, m_j`, :math:`m_j` the mass of cell
    :math:`j` (ages :math:`[j\Delta, (j+1)\Delta)`), high while the age is below ``h_s``.

    The cells below :math:`J = \lfloor h/\Delta \rfloor` count whole; of cell :math:`J`
    the ages :math:`[J\Delta, h)`, a share :math:`f = h/\Delta - J` of its width. With
    the ages uniform within the cell that is :math:`f\,m_J`; but a cell holds one step's
    avalanches, which follow the light's slope within the step. With the age density
    linear across the cell, slope :math:`\sigma` per cell, the share is

    .. math:: f\,m_J - \tfrac{f(1-f)}{2}\,\sigma, \qquad
              \sigma = \tfrac52 m_{J-1} - 4 m_{J-2} + \tfrac32 m_{J-3}

    (the midpoint rule's second-order term; :math:`\sigma` the derivative at cell
    :math:`J`'s centre of the quadratic through the three cells below, whose ages all
    count: the hazard of a non-paralyzable SPAD starts inside cell :math:`J` when
    :math:`h = t_d`, so cell :math:`J + 1` is no neighbour to difference with, and a
    stationary density, flat below :math:`t_d`, gets no term). Without it the level's
    end at ``h`` after a return came early or late by up to :math:`f(1-f)\Delta/2`
    times the return's relative slope per step: on the lab's white 2 m target at 250 ps
    steps an SST timing offset of -1.3 ps, a third of its error (docs/calibration.md,
    SST timing). For a fixed output pulse the same weights act on the edges
    (:func:`fixed_pulse_high`). Without a cut cell (:math:`f = 0`) or for :math:`J < 3`
    the plain shares :math:`\min(\max((h - j\Delta)/\Delta, 0), 1)`.

    >>> high_weights(3.0, 1.0, 5).tolist()
    [1.0, 1.0, 1.0, 0.0, 0.0]
    >>> w = high_weights(3.5, 1.0, 6)  # f = 1/2: exact for a linear density a + x
    >>> w.tolist(), float(w @ (2.0 + np.arange(6) + 0.5)), 2.0 * 3.5 + 3.5**2 / 2
    ([0.8125, 1.5, 0.6875, 0.5, 0.0, 0.0], 13.125, 13.125)
    """
    hf = np.clip((h_s - np.arange(n_cells) * dt_s) / dt_s, 0.0, 1.0)
    part = np.flatnonzero((hf > 0.0) & (hf < 1.0))
    if part.size and part[0] >= 3:
        big_j = int(part[0])
        f = float(hf[big_j])
        w = 0.5 * f * (1.0 - f)
        hf[big_j - 1] -= 2.5 * w
        hf[big_j - 2] += 4.0 * w
        hf[big_j - 3] -= 1.5 * w
    return hf


def fixed_pulse_high(edge: np.ndarray, tables: ChainTables) -> np.ndarray:
    r"""(..., n_steps): probability that a fixed-width output is high at each step instant,
    from the rising-edge probability per step ``edge`` (..., n_steps), periodic.

    With ``pulse_width_s = w`` no longer than the dead time, a SPAD's rising edges are at
    least :math:`t_d \ge w` apart (an edge needs the age :math:`\ge t_d` since the last
    avalanche or restart, every edge is one), so at most one pulse covers an instant and
    :math:`P(\text{high at } t) = \int_{t-w}^{t} \epsilon(u)\,du`, the expected edges in
    the pulse width before :math:`t` (exact). On the step grid, with the edges uniform
    within a step, an edge of step :math:`k-1-j` covers the instant :math:`k` with the
    share ``hf[j]`` of the chain's table (:func:`high_weights`: the step that the pulse's
    end cuts, read to second order with the edges' slope from the three steps after it).
    """
    hf = tables.hf
    j = np.flatnonzero(hf != 0.0)
    e = np.ascontiguousarray(edge, dtype=np.float64).reshape(-1, edge.shape[-1])
    out = _kernels.periodic_convolve(e, (j + 1).astype(np.int64), np.ascontiguousarray(hf[j]))
    return out.reshape(edge.shape)


def _g(spad: SpadParams, age_s: np.ndarray) -> np.ndarray:
    """Relative trigger probability a time ``age_s`` after the last avalanche [-]."""
    if spad.dead_time_model == "nonparalyzable":
        return (age_s >= spad.dead_time_s).astype(np.float64)
    if spad.dead_time_model == "paralyzable":
        return np.ones_like(age_s)
    # passive: PDP recovers with the excess bias (detector.recharge)
    return relative_pdp(excess_bias_fraction(age_s, spad.recharge_tau_s))


_NO_TRAPS = {"afterpulse_prob": 0.0, "afterpulse_tau_s": 1e-7, "afterpulse_weights": 1.0}
"""The afterpulse keys at one value: the cache key of :func:`_recharge_tables`."""


@dataclass(frozen=True, eq=False)
class _RechargeTables:
    """The part of :class:`ChainTables` the afterpulse keys do not change (read-only)."""

    h: float
    passive: bool
    paralyzable: bool
    fixed: bool
    n_c: int
    ages: np.ndarray
    w: np.ndarray
    g: np.ndarray
    gl: np.ndarray
    ef: np.ndarray
    hf: np.ndarray


@lru_cache(maxsize=8)
def _recharge_tables(spad: SpadParams, dt_s: float, tail_k: float) -> _RechargeTables:
    """The trap-free tables of :func:`chain_tables` (``spad``'s afterpulse keys unused)."""
    h = output_high_s(spad)
    t_d = spad.dead_time_s
    passive = spad.dead_time_model == "passive"
    paralyzable = spad.dead_time_model == "paralyzable"
    fixed = fixed_width(spad)
    # rising edges: avalanches (arrivals, paralyzable) at ages >= h_edge; with a fixed
    # output width (passive, paralyzable) that is the dead time, the width only sets hf
    h_edge = t_d if fixed else h
    reach = max(t_d, h) + (tail_k * spad.recharge_tau_s if passive and t_d > 0 else 0.0)
    n_c = int(math.ceil(reach / dt_s)) + 2
    # triangle of the ages a cell sweeps in one step: s in [0, 2 dt), peak at dt
    x = (np.arange(2 * _QUAD) + 0.5) / _QUAD  # in units of dt
    w = np.where(x < 1.0, x, 2.0 - x) / _QUAD
    ages = (np.arange(n_c)[:, None] + x[None, :]) * dt_s
    g = _g(spad, ages)
    gl = g @ w
    edge = (ages >= h_edge).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        ef = np.where(gl > 0.0, (g * edge) @ w / gl, 1.0)
    if paralyzable:
        ef = edge @ w  # every carrier "avalanches" (restart or edge)
    hf = high_weights(h, dt_s, n_c)
    return _RechargeTables(h, passive, paralyzable, fixed, n_c, ages, w, g, gl, ef, hf)


@lru_cache(maxsize=64)
def chain_tables(spad: SpadParams, dt_s: float, tail_k: float = 1.5) -> ChainTables:
    """Build the chain's tables for ``spad`` at step ``dt_s`` (cached).

    Parameters
    ----------
    spad : SpadParams
        Dead-time model, dead time, comparator, traps.
    dt_s : float
        Step [s].
    tail_k : float
        Passive: the tail starts at ``max(t_d, h) + tail_k * tau_r`` [-].

    The tables the traps do not change (the ages' quadrature, ``g``, ``gl``, ``ef``,
    ``hf``: most of the work) come from :func:`_recharge_tables`, cached apart, so that
    a fit of the afterpulse parameters rebuilds only the trap tables (the same
    arithmetic on the same arrays: identical tables).
    """
    rt = _recharge_tables(dataclasses.replace(spad, **_NO_TRAPS), dt_s, tail_k)
    h, passive, paralyzable, fixed, n_c = rt.h, rt.passive, rt.paralyzable, rt.fixed, rt.n_c
    ages, w, g, gl, ef, hf = rt.ages, rt.w, rt.g, rt.gl, rt.ef, rt.hf
    t_d = spad.dead_time_s
    taus = np.asarray(spad.trap_tau_s) if spad.afterpulse_prob > 0.0 else np.zeros(0)
    weights = np.asarray(spad.trap_weights)[: taus.size]
    # release density of the last avalanche's trap at age a, times g(a): first order
    dens = np.zeros_like(ages)
    for tau_c, w_c in zip(taus, weights, strict=True):
        dens += spad.afterpulse_prob * w_c * np.exp(-ages / tau_c) / tau_c
    ea = np.exp(-((g * dens) @ w) * dt_s)
    delta_c = dt_s / taus if taus.size else np.zeros(0)
    kappa_c = -np.expm1(-delta_c) / delta_c if taus.size else delta_c
    ap_rate = spad.afterpulse_prob * weights * delta_c * kappa_c if taus.size else delta_c
    ap_rho = np.exp(-delta_c)
    ap_cin = np.exp(-(n_c - 1) * delta_c) * kappa_c
    if passive and t_d > 0.0:
        delta = dt_s / spad.recharge_tau_s
        kappa = -math.expm1(-delta) / delta
        rho = math.exp(-delta)
        cin = math.exp(-(n_c - 1) * delta) * kappa
    else:
        kappa = rho = cin = 0.0

    def arr(x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(x, dtype=np.float64)

    return ChainTables(
        dt_s=dt_s,
        high_s=h,
        gl=arr(gl),
        ea=arr(ea),
        ef=arr(ef),
        hf=arr(hf),
        ap_rate=arr(ap_rate),
        ap_rho=arr(ap_rho),
        ap_cin=arr(ap_cin),
        tail_kappa=kappa,
        tail_rho=rho,
        tail_cin=cin,
        paralyzable=paralyzable,
        fixed_width=fixed,
    )


@dataclass(frozen=True, eq=False)
class SpadSolution:
    """Periodic steady state of one SPAD over one cycle of ``n_steps`` steps.

    Attributes
    ----------
    avalanche : (n_steps,) float
        Probability of an avalanche in step ``k`` (every avalanche: rising
        edges, re-triggers; for the paralyzable model, restarts) [-].
    edge : (n_steps,) float
        Probability of an output rising edge in step ``k`` [-].
    high : (n_steps,) float
        Probability that the output is high at the start of step ``k`` [-].
    state : tuple of ndarray
        (cells, tail) at the start of the cycle.
    cycles : int
        Cycles the fixed-point iteration ran.
    carriers_last : float
        Carriers of the cycle's last step (what the start state was made under) [-].
    trap_carriers : (n_steps,) float, optional
        Releases of traps older than the last avalanche's, per step, that the solution
        was made with on top of the given carriers (:func:`with_pending_traps`) [-].
    """

    avalanche: np.ndarray
    edge: np.ndarray
    high: np.ndarray
    state: tuple[np.ndarray, np.ndarray]
    cycles: int
    carriers_last: float = 0.0
    trap_carriers: np.ndarray | None = None


def initial_state(tables: ChainTables, rate: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Stationary state under a constant ``rate`` carriers per step (armed for 0).

    Renewal: the cells hold ``nu prod_{i<j} s_i`` (``s_i`` the survival of cell
    ``i``), the tail a geometric series of its survival ``q = 1 - a``; its means of
    ``exp(-a/tau)`` are ``rho a c_in / (1 - rho q)``, and ``a`` depends on them (the
    tail's closure, ``_kernels.stationary_state``: a fixed point); ``nu`` normalises.
    """
    if rate <= 0.0:
        tail = np.zeros(2 + tables.ap_rate.shape[0])
        tail[0] = 1.0  # armed and fully recharged, as the Monte-Carlo starts
        return np.zeros(tables.n_cells), tail
    t = tables
    return _kernels.stationary_state(
        t.gl, t.ea, rate, t.tail_kappa, t.tail_rho, t.tail_cin, t.ap_rate, t.ap_rho, t.ap_cin
    )


def _args(t: ChainTables) -> tuple:
    return (t.cl, t.ea, t.ef, t.hf, t.ap_rate, t.ap_rho, t.ap_cin, t.tail_kappa, t.tail_rho,
            t.tail_cin, t.paralyzable)  # fmt: skip


def solve_spad(
    rk: np.ndarray,
    tables: ChainTables,
    *,
    tol: float = 1e-11,
    max_cycles: int = 2000,
    start: tuple[np.ndarray, np.ndarray] | None = None,
) -> SpadSolution:
    """Periodic steady state of one SPAD with carrier counts ``rk`` per step.

    Parameters
    ----------
    rk : (n_steps,) float
        Expected triggering carriers per step at full bias (``expected.rates``) [-].
    tables : ChainTables
        From :func:`chain_tables` at the same step.
    tol : float
        Largest change of any state probability over a cycle at convergence [-].
    max_cycles : int
        Bound of the fixed-point iteration.
    start : (cells, tail), optional
        Initial state (e.g. a similar SPAD's solution); default the stationary state
        under the last step's carriers.
    """
    rk = np.ascontiguousarray(rk, dtype=np.float64)
    n = rk.shape[0]
    # default start: stationary under the carriers of the cycle's last step, i.e. what
    # the SPAD has seen just before the cycle starts (for a return well inside the
    # cycle, the steady state up to the tail of earlier returns)
    if start is None:
        u, tail = initial_state(tables, float(rk[-1]))
    else:
        u, tail = start[0].copy(), start[1].copy()
    av, edge, high, mass = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    cycles = _kernels.steady_state(
        rk, *_args(tables), tol, max_cycles, u, tail, av, edge, high, mass
    )
    if tables.fixed_width:
        high = fixed_pulse_high(edge, tables)
    return SpadSolution(av, edge, high, (u, tail), int(cycles), float(rk[-1]))


def first_edge_survival(rk: np.ndarray, tables: ChainTables, solution: SpadSolution) -> np.ndarray:
    """(n_steps + 1,) float: probability of no output rising edge from the cycle start to each
    step boundary, starting in the periodic steady state [-].

    The chain run once more with rising edges absorbed (first-passage time of
    the renewal process); re-triggers and restarts stay in it.
    """
    rk = np.ascontiguousarray(rk, dtype=np.float64)
    n = rk.shape[0]
    u, tail = (a.copy() for a in solution.state)
    av, edge, high, mass = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    _kernels.advance_cycle(rk, *_args(tables), True, u, tail, av, edge, high, mass)
    return np.concatenate([mass, [mass[-1] - edge[-1]]])


def pending_trap_carriers(
    rk: np.ndarray, tables: ChainTables, solution: SpadSolution
) -> np.ndarray:
    r"""(n_steps,) float: expected releases per step of the traps older than the last avalanche's.

    Every avalanche fills a trap of class :math:`c` with probability
    :math:`P_{ap} w_c` (the Monte-Carlo, ``detector._kernels.advance``), and a trap
    stays pending whatever the SPAD does later. All traps together release
    :math:`R_{all}(k) = \sum_c \pi_c A_c(k)` carriers in step :math:`k`, with
    :math:`A_c(k) = \kappa_c \sum_{m \ge 0} \nu(k-1-m)\, e^{-m\delta_c}` (periodic
    in the cycle; :math:`\nu` the avalanche probability per step,
    :math:`\delta_c = \Delta/\tau_c`, :math:`\kappa_c = (1-e^{-\delta_c})/\delta_c`,
    :math:`\pi_c` = ``ap_rate``, the release probability per step per unit trap
    value). The chain holds the last avalanche's trap as an age hazard; its
    releases are :math:`R_{last}(k) = \sum_c \pi_c E_c(k)`, :math:`E_c` the chain's
    mean of the same trap value over the ages (the same discretisation, so that
    :math:`R_{all} = R_{last}` when no avalanche followed). The difference is the
    release rate of the traps a later avalanche left pending (an exact expectation:
    traps are independent and memoryless); the chain takes them as Poisson carriers
    (mean field: their timing independent of the SPAD's present age, the one
    approximation). One cycle from ``solution`` (made with ``rk``), no feedback:
    :func:`with_pending_traps` solves the fixed point.
    """
    t = tables
    n = rk.shape[0]
    out = np.zeros(n)
    if t.ap_rate.shape[0] == 0:
        return out
    cell_v, kappa = t.trap_values
    u, tail = (a.copy() for a in solution.state)
    av, edge, high, mass = (np.empty(n) for _ in range(4))
    e = np.empty((t.ap_rate.shape[0], n))
    _kernels._advance_traps(
        np.ascontiguousarray(rk, np.float64), t.cl, t.ea, t.ef, t.hf, t.ap_rate, t.ap_rho,
        t.ap_cin, t.tail_kappa, t.tail_rho, t.tail_cin, cell_v, u, tail, av, edge, high, mass,
        e, np.empty(t.n_cells),
    )  # fmt: skip
    src = edge if t.paralyzable else av  # paralyzable restarts fill no trap
    _kernels._older_traps(src, e, t.ap_rate, t.ap_rho, kappa, out)
    return out


def with_pending_traps(
    rk: np.ndarray,
    tables: ChainTables,
    start: tuple[np.ndarray, np.ndarray],
    *,
    tol: float,
    max_cycles: int,
    extra: np.ndarray | None = None,
) -> SpadSolution:
    """Periodic steady state with the releases of older traps fed back (fixed point).

    From the state ``start``, every cycle runs with ``rk`` plus the
    :func:`pending_trap_carriers` of the cycle before (``_kernels.steady_state_traps``)
    until neither the state nor those carriers move by more than ``tol``; the
    solution's ``trap_carriers`` are the last ones (the chain without traps:
    ``_kernels.steady_state``, ``trap_carriers`` None). ``extra``: the first cycle's
    older-trap carriers (e.g. those of the solution ``start`` came from; default 0).
    """
    t = tables
    rk = np.ascontiguousarray(rk, dtype=np.float64)
    n = rk.shape[0]
    u, tail = start[0].copy(), start[1].copy()
    av, edge, high, mass = (np.empty(n) for _ in range(4))
    x0 = np.zeros(n) if extra is None else np.array(extra, dtype=np.float64)
    if t.ap_rate.shape[0] == 0:
        cycles = _kernels.steady_state(
            rk, *_args(t), tol, max_cycles, u, tail, av, edge, high, mass
        )
        return SpadSolution(av, edge, high, (u, tail), int(cycles), float(rk[-1]))
    cell_v, kappa = t.trap_values
    cycles = _kernels.steady_state_traps(
        rk, t.cl, t.ea, t.ef, t.hf, t.ap_rate, t.ap_rho, t.ap_cin, t.tail_kappa, t.tail_rho,
        t.tail_cin, t.paralyzable, cell_v, kappa, tol, max_cycles, u, tail, av, edge, high,
        mass, x0,
    )  # fmt: skip
    return SpadSolution(av, edge, high, (u, tail), int(cycles), float(rk[-1] + x0[-1]), x0)
