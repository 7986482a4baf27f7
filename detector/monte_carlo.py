r"""The SPAD Monte-Carlo: ``PhotonFlux`` -> ``Events``, whole or streamed in chunks.

After the sensor model of the reference paper (Patanwala et al., section IV):
photon arrivals with timing from the background and the laser return,
passive-quenched (or ideal dead-time) SPAD response for the configured PDP,
fill factor and dead time, plus dark counts, afterpulsing and crosstalk
between all the SPADs of the active array, and timing jitter.

What is simulated (docs/architecture.md, Baseline physics; equations in ``docs/detector.md``):

- Arrivals per SPAD: a Poisson process of rate
  :math:`\eta\,(s_i(t) + b_i) + DCR_i`, :math:`\eta = PDP \times FF`, with the
  signal rate :math:`s_i(t)` periodic in the laser period (the fine grid of the
  flux folded into one cycle) and the background :math:`b_i` and the DCR
  constant. Background and dark counts of the whole array form one Poisson
  stream (exponential gaps; SPAD from an alias table, then dark or
  background); each SPAD's signal is an inhomogeneous stream stepped in
  integrated-rate space.
- Free running: the SPAD state (last avalanche, output pulse, pending trap
  releases and crosstalk injections) carries over from cycle to cycle; at
  time 0 every SPAD is armed and fully recharged.
- Each carrier meets the dead-time model (``detector.dead_time``); an
  avalanche may fill a trap (``detector.afterpulse``) and fire neighbours
  (``detector.crosstalk``); its time stamp gets the jitter (``detector.jitter``).

Randomness comes only from the ``rng`` argument (a ``numpy.random.Generator``):
a fixed draw from it seeds the generators of the variate streams (see
``detector._kernels`` and ``detector._streams``). The same seed gives
bit-identical events, whatever the chunking of a stream and the number of
threads (``threads=1`` runs everything on the calling thread; by default one
helper thread makes the next blocks of variates while the kernel runs).
"""

from __future__ import annotations

import functools
import itertools
import logging
import math
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from detector import _kernels as K
from detector import _sfc64, _streams, effects
from detector.crosstalk import neighbour_indices, neighbour_probabilities
from detector.dead_time import get_dead_time_model
from detector.events import EVENT_DTYPE, Events
from spadbase.errors import ParameterError

if TYPE_CHECKING:
    from detector.params import SpadParams
    from optics.flux import PhotonFlux

__all__ = ["RunStats", "iter_events", "simulate", "simulate_into"]

log = logging.getLogger(__name__)

DEFAULT_MAX_CROSSTALK_GENERATIONS = 32


@dataclass(frozen=True)
class RunStats:
    """Counters of one simulation.

    Attributes
    ----------
    n_events : int
        Rows produced (output pulses).
    n_arrivals : int
        Carriers that reached a SPAD (photons x eta, dark, trap releases,
        crosstalk injections).
    n_lost : int
        Carriers that did not avalanche (dead SPAD, or not triggered during
        the passive recharge).
    n_extended : int
        Carriers that lengthened a running output pulse (paralyzable restarts,
        passive re-triggers).
    n_truncated : int
        Crosstalk injections dropped by the generation cap.
    """

    n_events: int
    n_arrivals: int
    n_lost: int
    n_extended: int
    n_truncated: int


def _check_flux(flux: PhotonFlux) -> tuple[np.ndarray, np.ndarray]:
    """Check the flux; return the SPAD (int64) and grid start (float64) of every signal row.

    Dense form (``row_spad`` None): one row per SPAD on one grid from ``t0_s``.
    Row form: ``row_spad`` (n_rows,) non-decreasing SPAD indices, ``t0_s``
    (n_rows,) finite starts.
    """
    n = flux.layout.n_spad
    sig = np.asarray(flux.signal_rate_cps)
    bg = np.asarray(flux.background_rate_cps)
    row_spad = getattr(flux, "row_spad", None)
    if row_spad is None:
        if sig.ndim != 2 or sig.shape[0] != n:
            raise ParameterError(
                "flux.signal_rate_cps", f"<shape {sig.shape}>",
                reason=f"must have shape ({n}, n_t)",
            )  # fmt: skip
        t0 = float(flux.t0_s)
        if not np.isfinite(t0):
            raise ParameterError("flux.t0_s", t0, reason="must be finite")
        rows, row_t0 = np.arange(n, dtype=np.int64), np.full(n, t0)
    else:
        rows = np.asarray(row_spad)
        if rows.ndim != 1 or (rows.size and not np.issubdtype(rows.dtype, np.integer)):
            raise ParameterError("flux.row_spad", f"<{rows.dtype} {rows.shape}>",
                                 reason="must be a 1-d integer array")  # fmt: skip
        rows = rows.astype(np.int64)
        if sig.ndim != 2 or sig.shape[0] != rows.size:
            raise ParameterError(
                "flux.signal_rate_cps", f"<shape {sig.shape}>",
                reason=f"must have shape ({rows.size}, n_t): one row per flux.row_spad",
            )  # fmt: skip
        if rows.size and (rows.min() < 0 or rows.max() >= n or np.any(np.diff(rows) < 0)):
            raise ParameterError(
                "flux.row_spad", "<array>", reason=f"must be non-decreasing SPADs in [0, {n})"
            )
        row_t0 = np.asarray(flux.t0_s, dtype=np.float64)
        if row_t0.shape != rows.shape or not np.all(np.isfinite(row_t0)):
            raise ParameterError("flux.t0_s", f"<shape {row_t0.shape}>",
                                 reason=f"must be ({rows.size},) finite row starts")  # fmt: skip
    if bg.shape != (n,):
        raise ParameterError(
            "flux.background_rate_cps", f"<shape {bg.shape}>", reason=f"must have shape ({n},)"
        )
    for key, arr in (("flux.signal_rate_cps", sig), ("flux.background_rate_cps", bg)):
        if arr.size and not (np.all(np.isfinite(arr)) and arr.min() >= 0.0):
            raise ParameterError(key, "<array>", reason="must be finite and >= 0")
    if not (np.isfinite(flux.period_s) and flux.period_s > 0.0):
        raise ParameterError("flux.period_s", flux.period_s, 0.0, reason="must be > 0")
    if sig.shape[1] and not (0.0 < flux.dt_s <= flux.period_s):
        raise ParameterError("flux.dt_s", flux.dt_s, 0.0, flux.period_s)
    return rows, np.ascontiguousarray(row_t0, dtype=np.float64)


# Block sizes of the variate streams (the last entry repeats). They are
# constants, not tuned per run: which generator makes a background arrival,
# and which auxiliary values the kernel skips, depend on them, and so do the
# results. Small first blocks let the kernel start early; large ones keep the
# hand-overs (some 20 us of Python each) few.
BG_BLOCKS = (1024, 2048, 8192, 16384)  # arrivals per background block
# (ux, ex, jz) values per auxiliary block: the largest is about what the
# automotive column uses per 37 000 background arrivals (the kernel moves to a
# new block when one kind runs out and skips what is left of the others)
AUX_BLOCKS = ((512, 1024, 512), (3072, 8192, 3072), (7680, 24576, 7680))
# Blocks the helper thread may make ahead of the kernel (and below which a
# stream goes first); the helper prefers background blocks, the larger work.
BG_LEAD = 6
BG_URGENT = 3
AUX_LEAD = 1


_AUX_INDEX = (K.I_XPOS, K.I_EPOS, K.I_JPOS)


def _block_size(schedule: tuple[int, ...], k: int) -> int:
    return schedule[min(k, len(schedule) - 1)]


def _quantile_table(u: np.ndarray) -> np.ndarray:
    from scipy import special

    z = special.ndtri(u)
    table = np.column_stack([z, np.append(np.diff(z), 0.0)])
    table.flags.writeable = False
    return table


@functools.cache
def _jitter_tables() -> tuple[np.ndarray, np.ndarray]:
    """The kernel's normal-quantile tables, flat: the exact quantile
    (``scipy.special.ndtri``) at node ``k`` in ``2k`` and the step to the next
    node in ``2k + 1``.

    Centre: u in [JIT_LO, 1 - JIT_LO]; tail: u in [JIT_TAIL_LO, JIT_LO]. Read-only.
    """
    centre = K.JIT_LO + np.arange(K.JIT_N + 1) / K.JIT_SCALE
    tail = K.JIT_TAIL_LO + np.arange(K.JIT_TAIL_N + 1) / K.JIT_TAIL_SCALE
    out = []
    for u in (centre, tail):
        flat = _quantile_table(u).ravel()
        flat.flags.writeable = False
        out.append(flat)
    return out[0], out[1]


def jitter_quantile(u: np.ndarray) -> np.ndarray:
    """The kernel's standard normal quantile of ``u`` (tables + AS 241), vectorised.

    Runs the kernels' own quantile code; the tests bound its error against
    ``scipy.special.ndtri``.
    """
    u = np.ascontiguousarray(u, dtype=np.float64)
    return K.quantiles(u.ravel(), *_jitter_tables()).reshape(u.shape)


def _safe_inv(x: np.ndarray) -> np.ndarray:
    """1 / x where x > 0, else 0 (the kernel never uses those entries)."""
    return np.where(x > 0.0, 1.0 / np.where(x > 0.0, x, 1.0), 0.0)


@functools.lru_cache(maxsize=64)
def _stage_tables(
    n_rows: int, n_cols: int, p_h: float, p_v: float, p_d: float, afterpulse_prob: float
) -> tuple[np.ndarray, np.ndarray]:
    """Neighbours and the per-SPAD decision stages (trap, then 8 neighbours).

    Returns ``(nb, stage)``: the neighbour indices, flat (n_spad * 8) int32,
    and the stage table, flat (n_spad * STG_W): the prefix products of the
    "no" probabilities, the "no" probabilities ``q``, their inverses (the
    last one: 1 / product of all) and the suffix products (layout
    ``detector._kernels.STG_*``). Cached: one scan uses one layout. Read-only.
    """
    nb = neighbour_indices(n_rows, n_cols)
    nb_p = neighbour_probabilities(nb, p_h, p_v, p_d)
    n = nb.shape[0]
    q = np.empty((n, K.N_STAGES))
    q[:, 0] = 1.0 - afterpulse_prob
    q[:, 1:] = 1.0 - nb_p
    stage = np.zeros((n, K.STG_W))
    pre = stage[:, K.STG_PRE : K.STG_PRE + K.N_STAGES + 1]
    pre[:, 0] = 1.0
    pre[:, 1:] = np.cumprod(q, axis=1)
    stage[:, K.STG_Q : K.STG_Q + K.N_STAGES] = q
    stage[:, K.STG_INV_Q : K.STG_INV_Q + K.N_STAGES] = _safe_inv(q)
    stage[:, K.STG_INV_Q + K.N_STAGES] = _safe_inv(pre[:, -1])
    suf = stage[:, K.STG_SUF : K.STG_SUF + K.N_STAGES + 1]
    suf[:, -1] = 1.0
    suf[:, :-1] = np.cumprod(q[:, ::-1], axis=1)[:, ::-1]
    out = (np.ascontiguousarray(nb.ravel()), stage.ravel())
    for a in out:
        a.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def _no_signal(n_spad: int) -> tuple[np.ndarray, ...]:
    """The signal tables of an array without signal (read-only)."""
    out = (np.zeros(n_spad), np.zeros(n_spad + 1, np.int64), np.zeros(1), np.ones(1),
           np.zeros(1))  # fmt: skip
    for a in out:
        a.flags.writeable = False
    return out


class _Background:
    """A block of the background + dark stream: records (times relative to
    the block's start) and the time of the last arrival [s]."""

    __slots__ = ("batch", "duration")

    def __init__(self, batch: np.ndarray, duration: float) -> None:
        self.batch = batch
        self.duration = duration


class _Run:
    """All state of one simulation: parameters, arrays for the kernel, variate streams."""

    def __init__(
        self,
        flux: PhotonFlux,
        spad: SpadParams,
        n_cycles: int,
        rng: np.random.Generator,
        max_generations: int,
        chunk_cycles: int,
        threads: int | None,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator")
        if int(n_cycles) < 1:
            raise ParameterError("n_cycles", n_cycles, 1)
        if int(max_generations) < 0:
            raise ParameterError("max_crosstalk_generations", max_generations, 0)
        threads = _streams.default_threads() if threads is None else int(threads)
        if threads < 1:
            raise ParameterError("threads", threads, 1)
        row_spad, row_t0 = _check_flux(flux)
        self.flux = flux
        self.spad = spad
        self.n_cycles = int(n_cycles)
        layout = flux.layout
        n = layout.n_spad
        period = float(flux.period_s)
        self.period = period
        eta = spad.detection_efficiency
        model = get_dead_time_model(spad.dead_time_model)

        # afterpulse and crosstalk decision stages, jitter tables
        nb, stage = _stage_tables(
            layout.n_rows, layout.n_cols, spad.crosstalk_h, spad.crosstalk_v,
            spad.crosstalk_d, spad.afterpulse_prob,
        )  # fmt: skip
        trap_tau = np.asarray(spad.trap_tau_s, np.float64)
        trap_cw = np.array(list(itertools.accumulate(spad.trap_weights)))
        trap_cw[-1] = 1.0
        self.tables = (nb, stage, trap_tau, trap_cw)
        jit_zd, jit_tail = _jitter_tables()

        # background + dark counts of all SPADs: one Poisson stream; the SPAD is
        # picked by an alias table, then dark with probability DCR / (bg + DCR)
        bg = np.ascontiguousarray(flux.background_rate_cps, np.float64)
        # effects that make the detection efficiency differ per SPAD scale its photon rates
        gain = effects.photon_gain(spad, n)
        if gain is not None:
            bg = bg * gain
        src, src_alias, total = K.source_table(bg, eta, spad.dcr_per_spad(n), stage)

        # --- variate streams (detector._streams): three generators from rng ------
        # background blocks alternate between generators 0 and 1; the other
        # variates (ux, ex, jz) come in blocks of generator 2; numpy's values,
        # made by detector._sfc64.fill
        gens = _streams.ChildGenerators(rng, 3)
        inv_rate = 1.0 / total if total > 0.0 else 0.0
        sigma = spad.jitter_sigma_s
        tail_f = spad.jitter_tail_fraction
        tail_tau = spad.jitter_tail_tau_s
        t_end = self.n_cycles * period
        durations: dict[int, float] = {}  # of the made background blocks past `known`
        known: list[Any] = [0, 0.0]  # blocks 0 .. known[0] - 1 are made and last known[1] in all
        empty = np.empty(0)

        def make_background(k: int, g: int) -> _Background:
            size = _block_size(BG_BLOCKS, k)
            state = gens.state(g)
            bufs = _streams.scratch(4, BG_BLOCKS[-1])  # the maker thread's own
            # numpy's gen.random, gen.standard_exponential (x 2 with a tail), in numba
            ua, ea = bufs[0][:size], bufs[1][:size]
            _sfc64.fill(state, ua, ea)
            et = bufs[2][:size] if tail_f > 0.0 else empty
            if tail_f > 0.0:
                _sfc64.fill(state, empty, et)
            batch = _streams.buffer(size, K.BATCH_DTYPE)
            dur = K.background_batch(ua, ea, et, inv_rate, sigma, tail_f, tail_tau, src,
                                     src_alias, stage, jit_zd, jit_tail, bufs[3][:size],
                                     batch)  # fmt: skip
            with _streams._LOCK:
                durations[k] = dur
                while known[0] in durations:
                    known[1] += durations.pop(known[0])
                    known[0] += 1
            return _Background(batch, dur)

        def background_needed(k: int) -> bool:
            # whether block k starts before the end of the run: the durations of
            # the blocks made before it, the mean for those being made (called
            # with the streams' lock held; a wrong guess costs time, not results)
            start = known[1]
            for j in range(known[0], k):
                start += durations.get(j, _block_size(BG_BLOCKS, j) * inv_rate)
            return start < t_end

        first = (AUX_BLOCKS[0][0], max(AUX_BLOCKS[0][1], n + K.E_RESERVE), AUX_BLOCKS[0][2])

        def make_aux(k: int, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            # uniforms, exponentials, then the jitter offsets, each after a head
            n_u, n_e, n_j = first if k == 0 else AUX_BLOCKS[min(k, len(AUX_BLOCKS) - 1)]
            state = gens.state(2)
            ux = _streams.buffer(K.STREAM_HEAD + n_u)
            ex = _streams.buffer(K.STREAM_HEAD + n_e)
            jz = _streams.buffer(K.STREAM_HEAD + n_j)
            _sfc64.fill(state, ux[K.STREAM_HEAD :], ex[K.STREAM_HEAD :])
            if sigma > 0.0 or tail_f > 0.0:
                bufs = _streams.scratch(4, BG_BLOCKS[-1])
                uj = bufs[0][:n_j]
                ej = bufs[1][:n_j] if tail_f > 0.0 else empty
                _sfc64.fill(state, uj, ej)
                K.jitter_block(uj, ej, sigma, tail_f, tail_tau, jit_zd, jit_tail,
                               jz[K.STREAM_HEAD :])  # fmt: skip
            else:
                jz[K.STREAM_HEAD :] = 0.0
            return ux, ex, jz

        # consumer's progress: time reached [s], auxiliary blocks taken
        self.progress = progress = [0.0, 0]

        def aux_needed(k: int) -> bool:
            # whether block k falls within the run's need, extrapolated from the
            # consumption so far (a guess: it costs time, not results; the
            # consumer makes what the guess misses)
            done = progress[0] / t_end
            if done < 0.1 or total <= 0.0:
                return True
            return k < 1.05 * progress[1] / done + 0.5

        # (without background and dark counts the kernel reads records that never come)
        bg_stream = _streams.Stream("background", 2, make_background, BG_LEAD, background_needed,
                                    BG_URGENT)  # fmt: skip
        aux_stream = _streams.Stream("auxiliary", 1, make_aux, AUX_LEAD, aux_needed)
        self.bg_stream = bg_stream if total > 0.0 else None
        self.aux_stream = aux_stream
        streams = [bg_stream] if total > 0.0 else []
        self.producer = _streams.Producer(streams + [aux_stream])
        weakref.finalize(self, self.producer.close)
        if threads > 1:  # the helper starts while the rest is built
            _streams.attach(self.producer)

        # signal: periodic inhomogeneous stream per SPAD
        # (rows of one grid each, grouped by SPAD; a SPAD's rows add)
        sig = np.ascontiguousarray(flux.signal_rate_cps, dtype=np.float64)
        if gain is not None and sig.size:
            sig = sig * gain[row_spad][:, None]
        if sig.shape[0] and sig.shape[1] and eta > 0.0:
            ptr, start, srate, cum, lam = K.fold_signal(
                sig, row_spad, row_t0, float(flux.dt_s), period, eta, n
            )
            self.sig: tuple[np.ndarray, ...] = (lam, ptr, start, srate, cum)
            # read-only as _no_signal's: numba types the flag, so a laser-on run
            # (a scan) and a laser-off one (spadscan spad) share one compiled
            # `advance` instead of compiling it twice (~5 CPU-s; issue 15)
            for a in self.sig:
                a.flags.writeable = False
        else:
            self.sig = _no_signal(n)
        lam = self.sig[0]

        # the kernel's parameters by name, from the registered effects (detector.effects)
        self.par = effects.kernel_record(
            spad, period_s=period, max_generations=int(max_generations), n_cycles=self.n_cycles
        )
        self.st_i = np.zeros(K.N_STATE, np.int64)
        self.st_f = np.zeros(K.N_STATE_F)
        self.track = model.code != K.MODEL_NONPARALYZABLE and spad.pulse_width_s == 0.0

        # SPAD state, flat (layout detector._kernels.SP_* / SPI_*): armed and
        # fully recharged at t = 0
        self.sp = np.zeros(n * K.SP_W)
        self.sp[K.SP_T_LAST :: K.SP_W] = -np.inf  # last avalanche [s]
        self.sp[K.SP_OUT_END :: K.SP_W] = -np.inf  # output high until [s]
        self.spi = np.zeros(n * K.SPI_W, np.int64)
        self.spi[K.SPI_OPEN_ROW :: K.SPI_W] = -1  # row that may still lengthen
        self.open_row = self.spi[K.SPI_OPEN_ROW :: K.SPI_W]
        self.out_end = self.sp[K.SP_OUT_END :: K.SP_W]
        self.heap = np.empty(2 * n + 256, K.HEAP_DTYPE)
        # expected rows: arrivals x (1 + crosstalk + afterpulse), per chunk
        per_cycle = (total * period + float(lam.sum())) * (
            1.0 + spad.crosstalk_total + spad.afterpulse_prob
        )
        chunk = min(self.n_cycles, max(1, int(chunk_cycles)))
        expect = per_cycle * chunk
        cap_o = int(1.02 * expect + 6.0 * math.sqrt(expect + 1.0)) + 256
        self.out = np.empty(cap_o, EVENT_DTYPE)
        self.done_cycle = 0  # rows of the cycles below this have been handed out

        # the kernel starts on empty blocks and asks for the first ones
        self.batch = np.zeros(1 if total > 0.0 else 4096, K.BATCH_DTYPE)
        self.batch["t"] = np.inf
        self.st_i[K.I_BPOS] = 1 if total > 0.0 else 0
        self.bg_duration = 0.0
        # the arrays of ux, ex, jz the kernel reads (of the last auxiliary block)
        self.values = [np.empty(K.STREAM_HEAD) for _ in range(3)]
        self.aux_last: tuple[np.ndarray, ...] | None = None
        for index in _AUX_INDEX:
            self.st_i[index] = K.STREAM_HEAD
        # the first (small) blocks
        self._next_values(K.NEED_EX)
        if self.bg_stream is not None:
            self._next_batch()

    # --- kernel driving -------------------------------------------------------

    def _args(self) -> tuple:
        ux, ex, jz = self.values
        return (
            self.par, self.st_i, self.st_f, self.batch, ux, ex, jz,
            *self.sig, *self.tables, self.sp, self.spi, self.heap, self.out,
        )  # fmt: skip

    def _next_values(self, status: int) -> None:
        """Hand the kernel the next auxiliary block (ux, ex and jz at once).

        The kind that ran out keeps its unread tail (moved into the head of
        its new array); the unread values of the other two are skipped. One
        hand-over per block instead of one per kind; which values are skipped
        depends on the consumption only, so the results stay reproducible.
        """
        block = self.producer.take(self.aux_stream)
        i = status - K.NEED_UX
        for j in range(3):
            index = _AUX_INDEX[j]
            current = self.values[j]
            if j == i:
                pos = int(self.st_i[index])
                left = current.shape[0] - pos
                head = K.STREAM_HEAD - left
                block[j][head : K.STREAM_HEAD] = current[pos:]
                self.st_i[index] = head
            else:
                self.st_i[index] = K.STREAM_HEAD
            self.values[j] = block[j]
        self.progress[1] += 1
        if self.aux_last is not None:
            _streams.release(*self.aux_last)
        self.aux_last = block

    def _next_batch(self) -> None:
        """Hand the kernel the next background block."""
        assert self.bg_stream is not None
        if self.bg_stream.want > 0:
            self.st_f[K.F_BASE] += self.bg_duration
            self.progress[0] = float(self.st_f[K.F_BASE])
        block = self.producer.take(self.bg_stream)
        if self.bg_stream.want > 1:
            _streams.release(self.batch)
        self.batch = block.batch
        self.bg_duration = block.duration
        self.st_i[K.I_BPOS] = 0

    def run_to(self, stop_cycle: int) -> None:
        """Advance the simulation until every arrival before ``stop_cycle`` is processed."""
        while True:
            status = K.advance(int(stop_cycle), *self._args())
            if status == K.DONE:
                return
            if status == K.NEED_BATCH:
                self._next_batch()
            elif K.NEED_UX <= status <= K.NEED_JZ:
                self._next_values(status)
            elif status == K.NEED_OUTPUT:
                cap = self.out.shape[0]
                grown = np.empty(int(cap * 1.5) + 1024, EVENT_DTYPE)
                grown[:cap] = self.out
                self.out = grown
            elif status == K.NEED_HEAP:
                cap = self.heap.shape[0]
                self.heap = np.concatenate([self.heap, np.empty(cap, K.HEAP_DTYPE)])
            else:  # pragma: no cover - kernel contract
                raise RuntimeError(f"detector kernel returned status {status}")

    def take(self, stop_cycle: int, final: bool) -> Events | None:
        """Hand out the finished rows (cycles whose rows can no longer change)."""
        n_out = int(self.st_i[K.I_NOUT])
        cyc = self.out["cycle"][:n_out]
        hold = self.n_cycles if final else int(stop_cycle)
        open_row, out_end = self.open_row, self.out_end
        if self.track:
            is_open = open_row >= 0
            if final:
                open_row[:] = -1
            else:
                live = is_open & (out_end > stop_cycle * self.period)
                if live.any():
                    hold = min(hold, int(cyc[open_row[live]].min()))
                open_row[is_open & ~live] = -1
        if final:
            self.producer.close()
        if hold <= self.done_cycle:
            return None
        if hold >= self.n_cycles:
            n_fin = n_out  # every row belongs to a cycle below n_cycles
        else:
            n_fin = int(np.searchsorted(cyc, hold, side="left"))
        rest = n_out - n_fin
        if final and rest == 0:
            data = self.out[:n_fin]  # no copy: the run ends here
            self.out = np.empty(0, EVENT_DTYPE)
        else:
            data = self.out[:n_fin].copy()
            if rest:
                self.out[:rest] = self.out[n_fin:n_out]
                open_row[open_row >= 0] -= n_fin
        self.st_i[K.I_NOUT] = rest
        ev = Events(data, hold - self.done_cycle, self.period, self.flux.layout, self.done_cycle)
        self.done_cycle = hold
        return ev

    def chunks(self, chunk_cycles: int) -> Iterator[Events]:
        """Run to the end, handing out the finished rows every ``chunk_cycles`` cycles."""
        step = max(1, int(chunk_cycles))
        for stop in range(step, self.n_cycles + step, step):
            stop = min(stop, self.n_cycles)
            self.run_to(stop)
            ev = self.take(stop, final=stop == self.n_cycles)
            if ev is not None:
                yield ev

    def stats(self, n_events: int) -> RunStats:
        st = self.st_i
        return RunStats(
            n_events=n_events,
            n_arrivals=int(st[K.I_ARRIVALS]),
            n_lost=int(st[K.I_LOST]),
            n_extended=int(st[K.I_EXTENDED]),
            n_truncated=int(st[K.I_TRUNCATED]),
        )


def iter_events(
    flux: PhotonFlux,
    spad: SpadParams,
    *,
    n_cycles: int,
    rng: np.random.Generator,
    chunk_cycles: int = 1024,
    max_crosstalk_generations: int = DEFAULT_MAX_CROSSTALK_GENERATIONS,
    threads: int | None = None,
) -> Iterator[Events]:
    """Simulate ``n_cycles`` laser cycles and yield the events in chunks of whole cycles.

    Parameters
    ----------
    flux : PhotonFlux
        Incident photon rates per SPAD (before fill factor and PDP) [1/s];
        ``flux.period_s`` is the laser cycle.
    spad : SpadParams
        SPAD parameters.
    n_cycles : int
        Laser cycles to simulate [-].
    rng : numpy.random.Generator
        The only source of randomness (advanced by an unspecified amount).
    chunk_cycles : int
        Cycles simulated between two hand-outs [-] [default 1024]. A chunk
        ends early where an output pulse is still running, so chunk sizes
        vary; ``Events.first_cycle`` and ``n_cycles`` say which cycles each
        chunk covers, and consecutive chunks tile ``0 .. n_cycles - 1``.
    max_crosstalk_generations : int
        Cap on crosstalk cascades [-] [default 32].
    threads : int or None
        1: everything on the calling thread; 2: one helper thread makes the
        next blocks of random variates meanwhile [default: 2 on a multi-core
        machine]. The events do not depend on it.

    Yields
    ------
    Events
        Rows of consecutive cycles, sorted by (cycle, t_s). Their
        concatenation equals :func:`simulate` with the same seed, bit for bit.
    """
    run = _Run(flux, spad, n_cycles, rng, max_crosstalk_generations, chunk_cycles, threads)
    yield from run.chunks(chunk_cycles)


def simulate_into(
    flux: PhotonFlux,
    spad: SpadParams,
    accumulate: Callable[[Events], None],
    *,
    n_cycles: int,
    rng: np.random.Generator,
    chunk_cycles: int = 1024,
    max_crosstalk_generations: int = DEFAULT_MAX_CROSSTALK_GENERATIONS,
    threads: int | None = None,
) -> RunStats:
    """Stream the events of one simulation into ``accumulate``, chunk by chunk.

    The fused path for full frames: memory stays at one chunk of events, and
    the pipeline calls this once per scan position (one active column) with
    that position's generator. Parameters as :func:`iter_events`.

    Returns
    -------
    RunStats
        Counters of the run.
    """
    run = _Run(flux, spad, n_cycles, rng, max_crosstalk_generations, chunk_cycles, threads)
    n_events = 0
    for ev in run.chunks(chunk_cycles):
        n_events += len(ev)
        accumulate(ev)
    return run.stats(n_events)


def simulate(
    flux: PhotonFlux,
    spad: SpadParams,
    *,
    n_cycles: int,
    rng: np.random.Generator,
    max_crosstalk_generations: int = DEFAULT_MAX_CROSSTALK_GENERATIONS,
    threads: int | None = None,
) -> Events:
    """Simulate ``n_cycles`` free-running laser cycles of a SPAD array.

    Parameters
    ----------
    flux : PhotonFlux
        Incident photon rates per SPAD (before fill factor and PDP) [1/s];
        ``flux.period_s`` is the laser cycle [s].
    spad : SpadParams
        SPAD parameters.
    n_cycles : int
        Laser cycles [-].
    rng : numpy.random.Generator
        The only source of randomness; the caller creates it from a
        ``numpy.random.SeedSequence``.
    max_crosstalk_generations : int
        Cap on crosstalk cascades [-] [default 32].
    threads : int or None
        1: everything on the calling thread; 2: one helper thread makes the
        next blocks of random variates meanwhile [default: 2 on a multi-core
        machine]. The events do not depend on it.

    Returns
    -------
    Events
        One row per output pulse, sorted by (cycle, t_s).

    Examples
    --------
    >>> import numpy as np
    >>> from detector import SpadParams, constant_flux, simulate
    >>> from raycast.sensor import SensorLayout
    >>> spad = SpadParams(pdp=1.0, fill_factor=1.0, pitch_m=15e-6, dead_time_s=10e-9,
    ...     dead_time_model="nonparalyzable", pulse_width_s=0.0, dcr_cps=0.0,
    ...     afterpulse_prob=0.0, afterpulse_tau_s=20e-9, crosstalk_h=0.0,
    ...     crosstalk_v=0.0, crosstalk_d=0.0, jitter_fwhm_s=0.0)
    >>> flux = constant_flux(SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6), 1e6, 1e-6)
    >>> ev = simulate(flux, spad, n_cycles=10, rng=np.random.default_rng(1))
    >>> ev.n_cycles, ev.counts_by_cause()["background"] == len(ev)
    (10, True)
    """
    run = _Run(flux, spad, n_cycles, rng, max_crosstalk_generations, n_cycles, threads)
    run.run_to(run.n_cycles)
    ev = run.take(run.n_cycles, final=True)
    assert ev is not None
    return ev
