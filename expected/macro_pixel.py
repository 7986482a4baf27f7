r"""One macro-pixel's SPADs in their periodic steady state, with crosstalk and jitter.

:func:`solve_macro_pixel` runs the per-SPAD chain (``expected.spad_chain``) for
every SPAD of the macro-pixel on one grid of the cycle and applies, each as a
separate step:

1. **Crosstalk** (docs/detector.md 3.6), first order: every avalanche of SPAD
   :math:`i` sends a carrier to its neighbour :math:`j` with the Table II
   probability :math:`p_{ij}` (``detector.crosstalk``, the real layout, across
   macro-pixel borders), ``crosstalk_delay_s`` later. The model adds
   :math:`\sum_i p_{ij}\,\nu_i(t - d)` to the carrier counts of :math:`j` as if
   they were Poisson, and re-solves to the fixed point; ``crosstalk_iterations``
   re-solutions give that many cascade generations (the crosstalk of crosstalk
   avalanches), and ``MacroPixelSolution.with_crosstalk_generations`` the same
   solution with more of them, solved on first use (``multi_event`` takes two,
   ``calibrate`` solves an SST run with three). Left out: the correlation between
   the source's avalanche and the target's state (both lit by the same pulse),
   and the simultaneity of the two pulses (the SST saturation treats the SPADs as
   independent). In the paralyzable model restarts fire no neighbour. The OR-combining
   architectures (``first_photon``, ``multi_event``) see the SPADs without the
   macro-pixel's own crosstalk: a crosstalk edge within the OR width or the
   converter dead time of its source adds nothing there (``multi_event`` keeps the
   target's later deadness: ``expected.architectures._multi_event_edges``).
2. **Jitter** (docs/detector.md 3.7): each time stamp moves by
   :math:`G + B E`; the expected edge density and output level of each SPAD are
   convolved (periodically) with that distribution (``detector.jitter.jitter_cdf``):
   exact in expectation for each SPAD, because the jitter of a pulse is
   independent of its start and width.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from detector.crosstalk import neighbour_indices, neighbour_probabilities
from detector.jitter import jitter_cdf
from expected import _kernels
from expected.rates import carrier_counts
from expected.spad_chain import (
    ChainTables,
    SpadSolution,
    chain_tables,
    first_edge_survival,
    fixed_pulse_high,
)

if TYPE_CHECKING:
    from detector.params import SpadParams
    from optics.flux import PhotonFlux

__all__ = ["MacroPixelSolution", "jitter_weights", "periodic_cumulative", "solve_macro_pixel"]


def steps_per_period(period_s: float, max_step_s: float) -> int:
    """Whole number of chain steps per laser period, each at most ``max_step_s`` [-]."""
    return max(int(math.ceil(period_s / max_step_s - 1e-9)), 1)


def jitter_weights(
    dt_s: float, n_steps: int, spad: SpadParams, *, instants: bool
) -> tuple[np.ndarray, np.ndarray]:
    """See :func:`_jitter_weights` (cached on the jitter's three parameters)."""
    return _jitter_weights(
        dt_s, n_steps, spad.jitter_sigma_s, spad.jitter_tail_fraction,
        spad.jitter_tail_tau_s, instants,
    )  # fmt: skip


@lru_cache(maxsize=64)
def _jitter_weights(
    dt_s: float, n_steps: int, sigma: float, f: float, tau: float, instants: bool
) -> tuple[np.ndarray, np.ndarray]:
    r"""Periodic convolution weights of the jitter on the step grid.

    Returns ``(shift, weight)``: a quantity at step ``k`` moves to step
    ``k + shift[m]`` with probability ``weight[m]``. For a density uniform
    within each step (``instants=False``),
    :math:`w_m = \int_0^1 [F((m+1-u)\Delta) - F((m-u)\Delta)]\,du`; for values at
    the step instants, :math:`w_m = F((m+\tfrac12)\Delta) - F((m-\tfrac12)\Delta)`,
    with :math:`F` the jitter CDF (``detector.jitter.jitter_cdf``).
    """
    if sigma <= 0.0 and f <= 0.0:
        return np.zeros(1, np.int64), np.ones(1)
    lo = -int(math.ceil(8.0 * sigma / dt_s)) - 1
    hi = int(math.ceil((8.0 * sigma + (40.0 * tau if f > 0 else 0.0)) / dt_s)) + 1
    hi = min(hi, lo + n_steps - 1)
    m = np.arange(lo, hi + 1)
    if instants:
        w = np.diff(jitter_cdf((np.append(m, hi + 1) - 0.5) * dt_s, sigma, f, tau))
    else:
        u = (np.arange(64) + 0.5) / 64
        edges = (np.append(m, hi + 1)[:, None] - u[None, :]) * dt_s
        w = np.diff(jitter_cdf(edges, sigma, f, tau), axis=0).mean(axis=1)
    keep = w > 1e-15
    w = w[keep]
    return m[keep], w / w.sum()


def _convolve(x: np.ndarray, shift: np.ndarray, weight: np.ndarray) -> np.ndarray:
    if shift.size == 1 and shift[0] == 0:
        return x
    x2 = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, x.shape[-1])
    out = _kernels.periodic_convolve(x2, np.asarray(shift, np.int64), np.asarray(weight))
    return out.reshape(x.shape)


def _periodic_spline(values: np.ndarray, dt_s: float, times_s: np.ndarray) -> np.ndarray:
    """The periodic cubic spline through ``values`` (..., n) at the instants ``k dt`` (period
    ``n dt``) at ``times_s`` in ``[0, n dt]`` (``_kernels.periodic_spline``): (..., len(times))."""
    n = values.shape[-1]
    y = np.ascontiguousarray(values, dtype=np.float64).reshape(-1, n)
    x = np.ascontiguousarray(np.asarray(times_s, dtype=np.float64).ravel() / dt_s)
    t = np.shape(times_s)
    return _kernels.periodic_spline(y, x).reshape(*values.shape[:-1], *t)


def periodic_cumulative(
    per_step: np.ndarray, dt_s: float, times_s: np.ndarray, *, cubic: bool = True
) -> np.ndarray:
    """Cumulative sum of a per-step quantity at arbitrary times (periodic extension).

    ``per_step`` (..., n_steps); returns (..., len(times)): the integral from
    the grid origin to each time. Between the step boundaries, where the sums
    are exact, the cumulative is a periodic cubic spline of its deviation from
    the mean slope (third order in the step for a smooth density: a bin edge
    that cuts a step takes the share the density's curvature gives it, not a
    uniform one). ``cubic=False``: linear (the density uniform within each step),
    cheaper, for the architectures' inner quantities.
    """
    n = per_step.shape[-1]
    period = n * dt_s
    cum = np.concatenate([np.zeros((*per_step.shape[:-1], 1)), np.cumsum(per_step, -1)], -1)
    total = cum[..., -1:]
    k = np.arange(n)
    dev = cum[..., :-1] - total * k / n  # periodic
    t = np.asarray(times_s, dtype=np.float64)
    wraps = np.floor(t / period)
    r = t - wraps * period
    if not cubic:
        x = r / dt_s
        i = np.minimum(x.astype(np.int64), n - 1)
        f = x - i
        return cum[..., i] + f * (cum[..., i + 1] - cum[..., i]) + wraps * total
    return _periodic_spline(dev, dt_s, r) + total * (r / period + wraps)


def periodic_interp(at_instants: np.ndarray, dt_s: float, times_s: np.ndarray) -> np.ndarray:
    """Periodic cubic-spline interpolation of values at the step instants at arbitrary times."""
    n = at_instants.shape[-1]
    t = np.asarray(times_s, dtype=np.float64)
    r = t - np.floor(t / (n * dt_s)) * (n * dt_s)
    return _periodic_spline(at_instants, dt_s, r)


@dataclass(frozen=True, eq=False)
class MacroPixelSolution:
    """The SPADs of one macro-pixel over one cycle, on the chain grid from ``origin_s``.

    The chains are solved on first use of what needs them (``sst`` and
    ``coincidence`` the SPADs with all crosstalk, ``first_photon`` and
    ``multi_event`` those without the macro-pixel's own), so that one
    architecture pays for its own solution only.

    Attributes
    ----------
    period_s, dt_s, origin_s : float
        Laser period, step, start of step 0 within the cycle [s].
    spads : (n,) int
        SPAD indices (row-major on the layout) [-].
    edge : (n, n_steps) float
        Probability of an output rising edge per step, time stamps jittered [-].
    high : (n, n_steps) float
        Probability that the output is high at each step instant, jittered [-].
    avalanche : (n, n_steps) float
        Probability of an avalanche per step (true time) [-].
    carriers : (n, n_steps) float
        Carrier counts the chain was solved with (crosstalk included) [-].
    tables : ChainTables
    solutions : tuple of SpadSolution
    spad : SpadParams, optional
        The parameters it was solved with (the noise model reads the jitter from it).
    crosstalk_in : (n, n) float, optional
        ``[a, b]``: probability that an avalanche of SPAD ``a`` fires SPAD ``b`` of the
        macro-pixel (None without crosstalk).
    jitter, jitter_level : (shift, weight)
        Jitter weights on the step grid for edges (densities) and levels (instants).
    edge_or, or_carriers, or_solutions
        The same without the crosstalk of the macro-pixel's own SPADs (only that
        from outside it), for the OR-combining architectures: a prompt crosstalk
        edge coincides with its source's, so it merges into the source's OR
        pulse (or falls in the converter's dead time) and never comes first.
    """

    period_s: float
    dt_s: float
    origin_s: float
    spads: np.ndarray
    tables: ChainTables
    jitter: tuple[np.ndarray, np.ndarray]
    jitter_level: tuple[np.ndarray, np.ndarray]
    _main: Callable[[], tuple[np.ndarray, tuple[SpadSolution, ...]]] = field(repr=False)
    _or: Callable[[], tuple[np.ndarray, tuple[SpadSolution, ...]]] | None = field(repr=False)
    crosstalk_delay_s: float = 0.0
    spad: SpadParams | None = None
    crosstalk_in: np.ndarray | None = None
    crosstalk_iterations: int = 1
    _cascade: Callable[[int], tuple[np.ndarray, tuple[SpadSolution, ...]]] | None = field(
        default=None, repr=False
    )
    _cache: dict[str, object] = field(default_factory=dict, repr=False)

    def _get(self, key: str) -> object:
        c = self._cache
        if key not in c:
            if key in ("carriers", "solutions", "edge", "high", "avalanche"):
                rows, sols = self._main()
                c["carriers"], c["solutions"] = _with_traps(rows, sols), sols
                c["edge"] = _convolve(np.stack([s.edge for s in sols]), *self.jitter)
                # the level at an instant: pulses moved by the jitter of their edge
                c["high"] = _convolve(np.stack([s.high for s in sols]), *self.jitter_level)
                c["avalanche"] = np.stack([s.avalanche for s in sols])
            elif self._or is None:
                c["or_carriers"], c["or_solutions"] = self.carriers, self.solutions
                c["edge_or"] = self.edge
            else:
                rows, sols = self._or()
                c["or_carriers"], c["or_solutions"] = _with_traps(rows, sols), sols
                c["edge_or"] = _convolve(np.stack([s.edge for s in sols]), *self.jitter)
        return c[key]

    @property
    def carriers(self) -> np.ndarray:
        return self._get("carriers")  # type: ignore[return-value]

    @property
    def solutions(self) -> tuple[SpadSolution, ...]:
        return self._get("solutions")  # type: ignore[return-value]

    @property
    def edge(self) -> np.ndarray:
        return self._get("edge")  # type: ignore[return-value]

    @property
    def high(self) -> np.ndarray:
        return self._get("high")  # type: ignore[return-value]

    @property
    def avalanche(self) -> np.ndarray:
        return self._get("avalanche")  # type: ignore[return-value]

    @property
    def or_carriers(self) -> np.ndarray:
        return self._get("or_carriers")  # type: ignore[return-value]

    @property
    def or_solutions(self) -> tuple[SpadSolution, ...]:
        return self._get("or_solutions")  # type: ignore[return-value]

    @property
    def edge_or(self) -> np.ndarray:
        return self._get("edge_or")  # type: ignore[return-value]

    @property
    def n_steps(self) -> int:
        return int(round(self.period_s / self.dt_s))

    @property
    def n_spad(self) -> int:
        return int(self.spads.shape[0])

    def with_crosstalk_generations(self, generations: int) -> MacroPixelSolution:
        """This macro-pixel with (at least) ``generations`` crosstalk cascade generations in
        its SPADs' carriers (``solve_macro_pixel``'s ``crosstalk_iterations``): itself when
        it has them or has no crosstalk, else a solution of its own (cached here) whose
        chains are solved on first use, from this one's lower generations. Its OR-side
        quantities (``edge_or``, ``or_solutions``) are its main ones, all crosstalk
        cascaded: for an architecture that takes the macro-pixel's own crosstalk pairs
        out itself (``expected.architectures._multi_event_edges``), not ``first_photon``."""
        if self._cascade is None or generations <= self.crosstalk_iterations:
            return self
        key = f"generations_{generations}"
        if key not in self._cache:
            cascade = self._cascade
            self._cache[key] = dataclasses.replace(
                self,
                crosstalk_iterations=generations,
                _main=lambda: cascade(generations),
                _or=None,
                _cache={},
            )
        return self._cache[key]  # type: ignore[return-value]

    def crosstalk_pairs(self, kind: str = "avalanche") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r"""Avalanches of one macro-pixel SPAD fired by another's, per step (true time).

        Returns ``(a, b, x)``: for each pair with :math:`p_{ab} > 0`, source ``a[m]``,
        target ``b[m]`` and ``x[m, k]`` the probability per cycle that an avalanche of
        ``a`` in step ``k - d`` fires ``b`` in step ``k``:
        :math:`x_{ab}(k) = p_{ab}\,\nu_a(k - d)\,\nu_b(k)/R_b(k)`, the target's
        avalanches per carrier (its mean relative trigger probability, dead time and
        recharge included) times the crosstalk carriers from ``a`` (first order, as the
        mean model). ``kind="edge"``: rising edges of both (the pairs that open two
        coincidence windows) instead of avalanches.
        """
        key = "pairs_" + kind
        if key not in self._cache:
            if self.crosstalk_in is None:
                self._cache[key] = (np.zeros(0, np.int64), np.zeros(0, np.int64),
                                    np.zeros((0, self.n_steps)))  # fmt: skip
            else:
                a, b = np.nonzero(self.crosstalk_in)
                if kind == "edge":
                    src = np.stack([s.edge for s in self.solutions])
                    tgt = src
                else:
                    src = np.stack([_crosstalk_source(s, self.tables) for s in self.solutions])
                    tgt = self.avalanche
                src = _delay(src, self.crosstalk_delay_s / self.dt_s)
                with np.errstate(invalid="ignore", divide="ignore"):
                    trig = np.where(self.carriers > 0.0, tgt / self.carriers, 0.0)
                x = self.crosstalk_in[a, b][:, None] * src[a] * np.clip(trig[b], 0.0, 1.0)
                self._cache[key] = (a, b, x)
        return self._cache[key]  # type: ignore[return-value]

    def first_edge_survival(self) -> np.ndarray:
        """(n, n_steps + 1): probability of no rising edge of each SPAD from the origin to each
        step boundary (true time; crosstalk from outside the macro-pixel only) [-]."""
        if "survival" not in self._cache:
            self._cache["survival"] = np.stack(
                [
                    first_edge_survival(self.or_carriers[i], self.tables, self.or_solutions[i])
                    for i in range(self.n_spad)
                ]
            )
        return self._cache["survival"]  # type: ignore[return-value]


def _solve_rows(
    rows: np.ndarray,
    tables: ChainTables,
    tol: float,
    starts: list[SpadSolution] | None = None,
    max_cycles: int = 2000,
) -> list[SpadSolution]:
    """Solve each row once (SPADs with the same carrier counts share one solution), each
    started from ``starts[i]``'s state or else from its stationary background state.

    With ``starts``, the start is shifted by the change of the stationary state
    between ``starts[i]``'s carriers and this row's (at the cycle's last step):
    what a change of the background level (crosstalk of background avalanches)
    does to the state at the cycle start, while the rest of that state (the
    tail of the return) is kept from the solved cycle. All rows in one numba call
    (``_kernels.solve_rows``)."""
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    first: dict[bytes, int] = {}
    which = np.empty(rows.shape[0], np.int64)
    heads: list[int] = []
    for i, row in enumerate(rows):
        key = row.tobytes()
        if key not in first:
            first[key] = len(heads)
            heads.append(i)
        which[i] = first[key]
    uniq = np.array(heads, np.int64)
    m, n = uniq.size, rows.shape[1]
    t = tables
    n_t = 2 + t.ap_rate.shape[0]
    u = np.empty((m, t.n_cells))
    tail = np.empty((m, n_t))
    if starts is not None:
        u_s = np.stack([starts[i].state[0] for i in uniq])
        t_s = np.stack([starts[i].state[1] for i in uniq])
        last = np.array([starts[i].carriers_last for i in uniq])
    else:
        u_s, t_s, last = u, tail, np.zeros(m)
    av, edge, high, mass = (np.empty((m, n)) for _ in range(4))
    cycles = np.empty(m, np.int64)
    traps = t.ap_rate.shape[0] > 0
    extra = np.zeros((m, n) if traps else (0, n))
    if traps and starts is not None:
        for g, i in enumerate(uniq):
            x = starts[i].trap_carriers
            if x is not None:
                extra[g] = x
    # with traps, solve_rows only makes the start states (0 cycles), with the older-trap
    # carriers of the start included in the carriers they are shifted to
    _kernels.solve_rows(
        rows[uniq] + extra if traps else rows[uniq], t.cl, t.ea, t.ef, t.hf, t.gl, t.ap_rate,
        t.ap_rho, t.ap_cin, t.tail_kappa, t.tail_rho, t.tail_cin, t.paralyzable, tol,
        0 if traps else max_cycles, starts is not None, u_s, t_s, last, u, tail, av, edge, high,
        mass, cycles,
    )  # fmt: skip
    if traps:
        # with the traps left pending by later avalanches (spad_chain.with_pending_traps)
        cell_v, kappa = t.trap_values
        _kernels.solve_rows_traps(
            rows[uniq], t.cl, t.ea, t.ef, t.hf, t.ap_rate, t.ap_rho, t.ap_cin, t.tail_kappa,
            t.tail_rho, t.tail_cin, t.paralyzable, cell_v, kappa, tol, max_cycles, u, tail, av,
            edge, high, mass, extra, cycles,
        )  # fmt: skip
    if t.fixed_width:  # the level of fixed-width pulses, from the edges
        high = fixed_pulse_high(edge, t)
    sols = [
        SpadSolution(
            av[g],
            edge[g],
            high[g],
            (u[g], tail[g]),
            int(cycles[g]),
            float(rows[uniq[g], -1] + extra[g, -1]) if traps else float(rows[uniq[g], -1]),
            extra[g] if traps else None,
        )  # fmt: skip
        for g in range(m)
    ]
    return [sols[g] for g in which]


def macro_spads(layout: object, macro: int) -> np.ndarray:
    """SPAD indices of macro-pixel ``macro`` on ``layout`` (row-major) [-]."""
    mos = np.asarray(layout.macro_of_spad)  # type: ignore[attr-defined]
    return np.flatnonzero(mos == macro)


def solve_macro_pixel(
    flux: PhotonFlux,
    spad: SpadParams,
    macro: int = 0,
    *,
    origin_s: float = 0.0,
    max_step_s: float = 250e-12,
    tail_k: float = 1.5,
    tol: float = 1e-6,
    crosstalk_iterations: int = 1,
    crosstalk_cycles: int = 2,
    max_cycles: int = 2000,
) -> MacroPixelSolution:
    """The periodic steady state of one macro-pixel's SPADs (see module notes).

    Parameters
    ----------
    flux : optics.PhotonFlux
        Incident photons per SPAD (the layout gives the neighbours for crosstalk).
    spad : SpadParams
        The [spad] section: the same parameters the Monte-Carlo reads.
    macro : int
        Macro-pixel index on the layout.
    origin_s : float
        Start of the chain grid within the cycle (the bin grid's ``t0_s``) [s].
    max_step_s : float
        Largest chain step; the step is ``period / ceil(period / max_step_s)`` [s].
    tail_k : float
        Passive tail start in recharge time constants (``expected.spad_chain``).
    tol : float
        Fixed-point tolerance per SPAD (1e-6: the histograms within ~2e-6 of their maximum
        of the converged ones, measured from dark to 100 klux).
    crosstalk_iterations : int
        Re-solutions with the crosstalk carriers of the previous one (1: first
        order in the crosstalk probabilities; each more adds one cascade generation).
    crosstalk_cycles : int
        Cycles of the chain without crosstalk, from the stationary background state, that
        give the crosstalk source (2: measured, the histograms within 1e-7 of their maximum
        of those with a converged source, Table II, dark to 100 klux; 1 cycle: 3.5e-4).
    max_cycles : int
        Bound of each SPAD's fixed-point iteration.
    """
    period = float(flux.period_s)
    n_steps = steps_per_period(period, max_step_s)
    dt = period / n_steps
    tables = chain_tables(spad, dt, tail_k)
    layout = flux.layout
    spads = macro_spads(layout, macro)
    base = carrier_counts(flux, spad, n_steps, origin_s)
    xt_total = spad.crosstalk_total
    shift, weight = jitter_weights(dt, n_steps, spad, instants=False)
    shift_h, weight_h = jitter_weights(dt, n_steps, spad, instants=True)
    if xt_total > 0.0 and crosstalk_iterations > 0:
        involved, inside, p_mat = _crosstalk_matrix(
            layout.n_rows, layout.n_cols, tuple(int(x) for x in spads), spad.crosstalk_h,
            spad.crosstalk_v, spad.crosstalk_d,
        )  # fmt: skip
        pos = {int(s): k for k, s in enumerate(involved)}
        idx = [pos[int(s)] for s in spads]
        delay_steps = spad.crosstalk_delay_s / dt
        # the crosstalk source from ``crosstalk_cycles`` cycles of the chain without
        # crosstalk, started in the stationary background state (its error enters the
        # carriers times the crosstalk probability); the main and the OR solutions are
        # then converged from there, each only when an architecture asks for it
        first = _solve_rows(base[involved], tables, tol, max_cycles=crosstalk_cycles)
        p_ext = np.where(inside[:, None], 0.0, p_mat)
        # levels[j]: the involved SPADs solved with j crosstalk generations (0: the
        # source chain above); rows[k]: the carriers with k generations, each made and
        # solved only when a solution asks for it
        levels: list[list[SpadSolution]] = [first]
        gen_rows: dict[int, np.ndarray] = {}
        src0 = _delay(np.stack([_crosstalk_source(s, tables) for s in first]), delay_steps)
        ext_extra = p_ext.T @ src0

        def carriers_with(k: int) -> np.ndarray:
            if k not in gen_rows:
                src = src0
                if k > 1:
                    src = np.stack([_crosstalk_source(s, tables) for s in level(k - 1)])
                    src = _delay(src, delay_steps)
                gen_rows[k] = base[involved] + p_mat.T @ src
            return gen_rows[k]

        def level(j: int) -> list[SpadSolution]:
            while len(levels) <= j:
                k = len(levels)
                levels.append(_solve_rows(carriers_with(k), tables, tol, levels[k - 1],
                                          max_cycles=max_cycles))  # fmt: skip
            return levels[j]

        first_idx = [first[i] for i in idx]
        p_in = p_mat[np.ix_(idx, idx)]

        def cascade(k: int) -> tuple[np.ndarray, tuple[SpadSolution, ...]]:
            # converged from the state with one generation less, shifted to the new
            # background
            rows_k = carriers_with(k)[idx]
            st = [level(k - 1)[i] for i in idx]
            return rows_k, tuple(_solve_rows(rows_k, tables, tol, st, max_cycles))

        def main() -> tuple[np.ndarray, tuple[SpadSolution, ...]]:
            return cascade(crosstalk_iterations)

        # the OR architectures: crosstalk from outside the macro-pixel only
        or_rows = base[spads] + ext_extra[idx]

        def orr() -> tuple[np.ndarray, tuple[SpadSolution, ...]]:
            return or_rows, tuple(_solve_rows(or_rows, tables, tol, first_idx, max_cycles))

        or_builder = orr
    else:
        carriers = base[spads]

        def main() -> tuple[np.ndarray, tuple[SpadSolution, ...]]:
            return carriers, tuple(_solve_rows(carriers, tables, tol, max_cycles=max_cycles))

        or_builder = None  # the same as the main solution
        cascade = None  # type: ignore[assignment]
        p_in = None
    return MacroPixelSolution(
        period_s=period,
        dt_s=dt,
        origin_s=origin_s,
        spads=spads,
        tables=tables,
        crosstalk_delay_s=spad.crosstalk_delay_s,
        jitter=(shift, weight),
        jitter_level=(shift_h, weight_h),
        spad=spad,
        crosstalk_in=p_in,
        crosstalk_iterations=crosstalk_iterations,
        _main=main,
        _or=or_builder,
        _cascade=cascade,
    )


@lru_cache(maxsize=64)
def _crosstalk_matrix(
    n_rows: int, n_cols: int, spads: tuple[int, ...], p_h: float, p_v: float, p_d: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The macro-pixel's SPADs and their neighbours (``involved``), which of them are in
    the macro-pixel, and ``p_mat[a, b]``, the probability that an avalanche of involved
    SPAD ``a`` fires ``b`` (``detector.crosstalk``, Table II on the real layout)."""
    nb = neighbour_indices(n_rows, n_cols)
    prob = neighbour_probabilities(nb, p_h, p_v, p_d)
    sp = np.asarray(spads, np.int64)
    involved = np.unique(np.concatenate([sp, nb[sp].ravel()]))
    involved = involved[involved >= 0]
    pos = {int(s): k for k, s in enumerate(involved)}
    p_mat = np.zeros((involved.size, involved.size))
    for a, s in enumerate(involved):
        for slot in range(nb.shape[1]):
            t = int(nb[s, slot])
            if t >= 0 and t in pos:
                p_mat[a, pos[t]] += prob[s, slot]
    for arr in (involved, p_mat):
        arr.setflags(write=False)
    return involved, np.isin(involved, sp), p_mat


def _with_traps(rows: np.ndarray, sols: tuple[SpadSolution, ...]) -> np.ndarray:
    """The carriers each solution was made with: ``rows`` plus its pending-trap releases."""
    extra = [s.trap_carriers for s in sols]
    if all(x is None for x in extra):
        return rows
    return rows + np.stack([np.zeros(rows.shape[1]) if x is None else x for x in extra])


def _crosstalk_source(sol: SpadSolution, tables: ChainTables) -> np.ndarray:
    """Avalanches that fire neighbours: all of them, but only rising edges when paralyzable."""
    return sol.edge if tables.paralyzable else sol.avalanche


def _delay(x: np.ndarray, steps: float) -> np.ndarray:
    """Periodic delay by a fractional number of steps (linear split between two shifts)."""
    if steps <= 0.0:
        return x
    k = int(math.floor(steps))
    f = steps - k
    return (1.0 - f) * np.roll(x, k, axis=-1) + f * np.roll(x, k + 1, axis=-1)
