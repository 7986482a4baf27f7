r"""The chain every simulation runs: photons -> avalanches -> every TDC architecture -> depth.

One definition of what ``spadscan histogram`` (one macro-pixel at a plane),
``spadscan scan`` (every position of a frame) and ``spadscan lab`` (Fig. 5's
measurements) do after the tracing, and of what calibration's synthetic
measurements and design sweeps reuse (docs/architecture.md, "spadscan"):

1. :func:`flux_from_response`: the traced ``OpticalResponse`` becomes incident
   photon rates per SPAD (``optics.photon_flux`` with the config's laser,
   ambient, filter, stray light and time step);
2. :func:`run_chain`: ``detector.simulate_into`` streams the SPAD Monte-Carlo's
   avalanches chunk by chunk into ``tdc.HistogramAccumulator``, so that *every
   architecture sees the same avalanches* and memory stays at one chunk; the
   histograms give one ``tdc.estimate_depth`` each.

Measurements
------------
A run of :math:`n` cycles may be cut into measurements of :math:`C` cycles
(``measurement_cycles``; :math:`C` divides :math:`n`): the SPADs run freely
across the borders (dead times, recharge and pending afterpulses carry over,
as on the instrument), while the converters and the histogram memory start
afresh with each measurement (:func:`split_at_measurements`), which drops at
most one cycle's overlap per border (1 in :math:`C`). Without
``measurement_cycles`` the whole run is one measurement.

Stages
------
:class:`StageTimer` charges wall time to the stage that is running (the
innermost one when stages nest, so that the times add up to the total) and
names the innermost stage in any exception that passes through (``stage NAME,
model MODEL``, shown by the CLI with ``-v``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from detector import Events, RunStats, SpadParams
    from optics import PhotonFlux
    from raycast import OpticalResponse
    from spadscan.config import Config
    from tdc import DepthEstimate, DepthParams, Histogram, HistogramAccumulator, TdcParams

__all__ = [
    "MAX_CHUNK_CYCLES",
    "ChainParams",
    "ChainResult",
    "Measurement",
    "StageTimer",
    "flux_from_response",
    "measurement_chunk_cycles",
    "run_chain",
    "split_at_measurements",
]

MAX_CHUNK_CYCLES = 16_384
"""Longest chunk of a measured stream handed out at once [cycles] (memory bound)."""


# ----------------------------------------------------------------------------- stages
class StageTimer:
    """Wall time per stage, and the stage named in any exception passing through.

    Attributes
    ----------
    elapsed_s : dict of str to float
        Wall time charged to each key so far [s]; a stage nested in another is
        charged to its own key only, so the values add up to the wall time
        spent inside stages.

    Examples
    --------
    >>> timer = StageTimer()
    >>> with timer.stage("detector", "passive", key="detector_tdc"):
    ...     with timer.stage("depth", "cmm"):
    ...         pass
    >>> sorted(timer.elapsed_s)
    ['depth', 'detector_tdc']
    """

    def __init__(self) -> None:
        self.elapsed_s: dict[str, float] = {}
        self._open: list[str] = []  # keys of the stages entered, innermost last
        self._since = 0.0

    def _charge(self) -> None:
        """Charge the time since the last change to the innermost open stage."""
        now = time.perf_counter()
        if self._open:
            key = self._open[-1]
            self.elapsed_s[key] = self.elapsed_s.get(key, 0.0) + (now - self._since)
        self._since = now

    def stage(self, name: str, model: str | None = None, *, key: str | None = None) -> _Stage:
        """Run the ``with`` body as stage ``name`` (timed under ``key``, default ``name``).

        Parameters
        ----------
        name : str
            Stage named in an exception's note (``raycast``, ``optics``,
            ``detector``, ``tdc``, ``depth``).
        model : str, optional
            The model or variant running, added to the note.
        key : str, optional
            Key of :attr:`elapsed_s` the time goes to [default: ``name``];
            several stages may share one.
        """
        return _Stage(self, name, model, name if key is None else key)


class _Stage:
    """One ``with timer.stage(...)`` block (a class, not a generator: it runs per chunk)."""

    __slots__ = ("key", "model", "name", "timer")

    def __init__(self, timer: StageTimer, name: str, model: str | None, key: str) -> None:
        self.timer, self.name, self.model, self.key = timer, name, model, key

    def __enter__(self) -> None:
        self.timer._charge()
        self.timer._open.append(self.key)

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, _tb: Any
    ) -> None:
        self.timer._charge()
        self.timer._open.pop()
        # the innermost stage knows best where it failed; outer ones add nothing
        if isinstance(exc, Exception) and not any(
            n.startswith("stage ") for n in getattr(exc, "__notes__", ())
        ):
            exc.add_note(f"stage {self.name}" + (f", model {self.model}" if self.model else ""))


# ----------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class ChainParams:
    """What the chain needs after the flux: SPADs, converters and depth extraction.

    Attributes
    ----------
    spad : detector.SpadParams
        The SPAD Monte-Carlo's parameters (``[spad]``).
    tdc : tdc.TdcParams
        The converters' parameters (``[tdc]``).
    depth : tdc.DepthParams
        Depth extraction (``tdc.depth_*``; the ``ml`` template width is the
        laser's pulse FWHM).
    irradiance_w_m2 : float or None
        ``ambient.irradiance_w_m2``, which a run too large for memory is refused
        by name with (``spadscan.budget``) [default: unknown].
    """

    spad: SpadParams
    tdc: TdcParams
    depth: DepthParams
    irradiance_w_m2: float | None = None

    @classmethod
    def from_config(cls, config: Config) -> ChainParams:
        """The chain's parameters of a config: ``spad``, ``tdc`` and ``laser.pulse_fwhm_s``."""
        import tdc

        depth = dataclasses.replace(
            tdc.DepthParams.from_tdc(config.tdc), pulse_fwhm_s=config.laser.pulse_fwhm_s
        )
        return cls(
            spad=config.spad,
            tdc=config.tdc,
            depth=depth,
            irradiance_w_m2=config.ambient.irradiance_w_m2,
        )


def flux_from_response(
    response: OpticalResponse, config: Config, timer: StageTimer | None = None
) -> PhotonFlux:
    """Incident photon rates per SPAD of a traced response, with the config's optics.

    Parameters
    ----------
    response : raycast.OpticalResponse
        Signal samples and background coupling per SPAD.
    config : Config
        ``laser``, ``ambient``, ``filter``, ``instrument`` (stray light, ghost)
        and ``numerics.time_step_s``.
    timer : StageTimer, optional
        Timed as stage ``optics`` (model: the pulse shape).

    Returns
    -------
    optics.PhotonFlux
    """
    import optics

    with (timer or StageTimer()).stage("optics", config.laser.pulse_shape):
        return optics.photon_flux(
            response,
            config.laser,
            config.ambient,
            config.filter,
            config.instrument,
            time_step_s=config.numerics.time_step_s,
        )


# ----------------------------------------------------------------------------- measurements
def split_at_measurements(
    events: Events, cycles_per_measurement: int
) -> Iterator[tuple[int, Events]]:
    r"""Cut one chunk of a stream at the measurement borders (multiples of ``C`` cycles).

    Parameters
    ----------
    events : detector.Events
        A chunk of whole cycles ``first_cycle .. first_cycle + n_cycles - 1``.
    cycles_per_measurement : int
        :math:`C` [cycles].

    Yields
    ------
    (int, detector.Events)
        Measurement index :math:`\lfloor c / C \rfloor` and the rows of its cycles
        inside the chunk (``first_cycle`` and ``n_cycles`` set), in order; a
        chunk inside one measurement is yielded as it is.
    """
    from detector import Events

    first = int(events.first_cycle)
    end = first + int(events.n_cycles)
    if first // cycles_per_measurement == (end - 1) // cycles_per_measurement:
        yield first // cycles_per_measurement, events
        return
    cycle = events.data["cycle"]
    start = first
    while start < end:
        index = start // cycles_per_measurement
        stop = min(end, (index + 1) * cycles_per_measurement)
        a, b = np.searchsorted(cycle, [start, stop], side="left")
        yield index, Events(events.data[a:b], stop - start, events.period_s, events.layout, start)
        start = stop


def measurement_chunk_cycles(cycles_per_measurement: int) -> int:
    """Chunk length dividing a measurement into equal parts of at most :data:`MAX_CHUNK_CYCLES`."""
    parts = -(-cycles_per_measurement // MAX_CHUNK_CYCLES)
    return -(-cycles_per_measurement // parts)


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class Measurement:
    """The histograms and depth of one measurement (every macro-pixel).

    Attributes
    ----------
    index : int
        Measurement :math:`j`, cycles :math:`[jC, (j+1)C)`.
    histograms : dict of str to tdc.Histogram, or None
        One per architecture, when kept (``keep_histograms``).
    depth : dict of str to tdc.DepthEstimate
        One per architecture.
    """

    index: int
    histograms: dict[str, Histogram] | None
    depth: dict[str, DepthEstimate]


@dataclass(frozen=True, eq=False)
class ChainResult:
    """What one run of the chain produced.

    Attributes
    ----------
    architectures : tuple of str
        Architectures run, in order.
    n_cycles : int
        Laser cycles simulated [-].
    measurement_cycles : int
        Cycles per measurement, :math:`C` [-] (``n_cycles`` for one measurement).
    measurements : tuple of Measurement
        In order; one without ``measurement_cycles``.
    counts_by_cause : dict of str to int, or None
        Avalanches by cause (every ``detector.Cause``, lower-case names) [-];
        None when not counted (``count_causes=False``).
    stats : detector.RunStats
        Counters of the SPAD Monte-Carlo.
    events : detector.Events or None
        The avalanches, when kept (``keep_events``).
    elapsed_s : dict of str to float
        Wall time per stage [s] (the timer's, including stages timed before
        the chain when a timer was passed in).
    """

    architectures: tuple[str, ...]
    n_cycles: int
    measurement_cycles: int
    measurements: tuple[Measurement, ...]
    counts_by_cause: dict[str, int] | None
    stats: RunStats
    events: Events | None
    elapsed_s: dict[str, float]

    @property
    def avalanches(self) -> int:
        """SPAD output pulses of the run, every cause [-]."""
        return int(self.stats.n_events)

    def _single(self) -> Measurement:
        if len(self.measurements) != 1:
            raise ValueError(
                f"the run holds {len(self.measurements)} measurements: use .measurements"
            )
        return self.measurements[0]

    @property
    def histograms(self) -> dict[str, Histogram]:
        """The histograms of a run of one measurement, name -> Histogram."""
        hists = self._single().histograms
        if hists is None:
            raise ValueError("the histograms were not kept (keep_histograms=False)")
        return hists

    @property
    def depth(self) -> dict[str, DepthEstimate]:
        """The depth estimates of a run of one measurement, name -> DepthEstimate."""
        return self._single().depth


class _Sink:
    """The ``accumulate`` side of the stream: causes counted, TDCs and depth per measurement."""

    def __init__(
        self,
        params: ChainParams,
        names: tuple[str, ...],
        measurement_cycles: int,
        *,
        keep_histograms: bool,
        keep_events: bool,
        count_causes: bool,
        on_measurement: Callable[[Measurement], None] | None,
        timer: StageTimer,
    ) -> None:
        from detector import Cause

        self.params, self.names, self.cycles = params, names, measurement_cycles
        self.keep_histograms, self.on_measurement, self.timer = (
            keep_histograms,
            on_measurement,
            timer,
        )
        self.tdc_model = ", ".join(names)
        self.by_cause = {c.name.lower(): 0 for c in Cause} if count_causes else None
        self.chunks: list[Events] | None = [] if keep_events else None
        self.measurements: list[Measurement] = []
        # the measurement being filled; the first made before the detector allocates its buffers
        self._acc: HistogramAccumulator | None = self._new_accumulator()
        self._full: tuple[int, HistogramAccumulator] | None = None  # filled, not yet finished

    def __call__(self, events: Events) -> None:
        if self.by_cause is not None:
            for cause, n in events.counts_by_cause().items():
                self.by_cause[cause] += n
        if self.chunks is not None:
            self.chunks.append(events)
        with self.timer.stage("tdc", self.tdc_model, key="detector_tdc"):
            for index, part in split_at_measurements(events, self.cycles):
                if self._acc is None:
                    self.finish()
                    self._acc = self._new_accumulator()
                self._acc(part)  # one chunk, every architecture
                if self._acc.n_cycles == self.cycles:
                    self._full, self._acc = (index, self._acc), None

    def _new_accumulator(self) -> HistogramAccumulator:
        import tdc

        return tdc.HistogramAccumulator(self.params.tdc, list(self.names))

    def finish(self) -> None:
        """Histograms and depth of the filled measurement, if any.

        Called when the next measurement starts and once the stream has ended,
        so that the last one (the only one of a histogram or a scan position)
        is finished after the detector has freed its buffers, not beside them.
        """
        import tdc

        if self._full is None:
            return
        (index, acc), self._full = self._full, None
        hists = acc.histograms(snapshot=False)  # the accumulator is dropped here
        with self.timer.stage("depth", self.params.depth.method):
            depth = {n: tdc.estimate_depth(hists[n], self.params.depth) for n in self.names}
        m = Measurement(index, hists if self.keep_histograms else None, depth)
        self.measurements.append(m)
        if self.on_measurement is not None:
            self.on_measurement(m)


# ----------------------------------------------------------------------------- the chain
def run_chain(
    flux: PhotonFlux,
    params: Config | ChainParams,
    architectures: Sequence[str] | None,
    n_cycles: int,
    rng: np.random.Generator,
    *,
    measurement_cycles: int | None = None,
    keep_histograms: bool = True,
    keep_events: bool = False,
    count_causes: bool = True,
    on_measurement: Callable[[Measurement], None] | None = None,
    chunk_cycles: int | None = None,
    threads: int | None = None,
    timer: StageTimer | None = None,
) -> ChainResult:
    """Photons -> avalanches -> every architecture -> depth, for one flux.

    Parameters
    ----------
    flux : optics.PhotonFlux
        Incident photon rates per SPAD (:func:`flux_from_response`).
    params : Config or ChainParams
        A resolved config, or the chain's parameters directly (a sweep over
        SPAD or TDC settings needs no config).
    architectures : sequence of str or None
        Names of ``tdc.ARCHITECTURES`` (checked by the caller), or None for all.
    n_cycles : int
        Laser cycles of the SPAD stream [-].
    rng : numpy.random.Generator
        The SPAD Monte-Carlo's generator (its only randomness).
    measurement_cycles : int, optional
        Cut the stream into measurements of this many cycles, each with fresh
        converters (module notes); must divide ``n_cycles`` [default: one
        measurement of ``n_cycles``].
    keep_histograms : bool
        Keep every measurement's histograms (a run of many measurements may
        keep their depth only).
    keep_events : bool
        Keep the avalanches (memory grows with the cycles).
    count_causes : bool
        Count the avalanches by cause (a pass over every chunk: 0.2 ms per
        automotive column of 125 000 avalanches, 1 % of a frame that does
        without them).
    on_measurement : callable, optional
        Called with each finished :class:`Measurement` (progress).
    chunk_cycles : int, optional
        Cycles the detector simulates between two hand-outs [default: the
        detector's, or :func:`measurement_chunk_cycles` with
        ``measurement_cycles``]. The numbers do not depend on it.
    threads : int, optional
        ``detector.simulate_into`` threads (the numbers do not depend on it).
    timer : StageTimer, optional
        Where the stages' times go (``detector_tdc``, ``depth``) [default: a new one].

    Returns
    -------
    ChainResult

    Raises
    ------
    ValueError
        ``measurement_cycles`` does not divide ``n_cycles``.
    """
    import detector
    import tdc

    p = params if isinstance(params, ChainParams) else ChainParams.from_config(params)
    names = tuple(tdc.ARCHITECTURES) if architectures is None else tuple(architectures)
    n = int(n_cycles)
    cycles = n if measurement_cycles is None else int(measurement_cycles)
    if cycles < 1 or n % cycles:
        raise ValueError(f"measurement_cycles = {cycles} does not divide n_cycles = {n}")
    if chunk_cycles is None and measurement_cycles is not None:
        chunk_cycles = measurement_chunk_cycles(cycles)
    chunking = {} if chunk_cycles is None else {"chunk_cycles": int(chunk_cycles)}
    timer = StageTimer() if timer is None else timer
    sink = _Sink(
        p,
        names,
        cycles,
        keep_histograms=keep_histograms,
        keep_events=keep_events,
        count_causes=count_causes,
        on_measurement=on_measurement,
        timer=timer,
    )
    from spadscan.budget import DEFAULT_CHUNK_CYCLES, check_detector_load

    # refused here, before the detector reserves its memory (issue 16, item 7)
    check_detector_load(
        flux,
        p.spad,
        n,
        irradiance_w_m2=p.irradiance_w_m2,
        chunk_cycles=DEFAULT_CHUNK_CYCLES if chunk_cycles is None else int(chunk_cycles),
    )
    with timer.stage("detector", p.spad.dead_time_model, key="detector_tdc"):
        stats = detector.simulate_into(
            flux, p.spad, sink, n_cycles=n, rng=rng, threads=threads, **chunking
        )
    with timer.stage("tdc", sink.tdc_model, key="detector_tdc"):
        sink.finish()
    if len(sink.measurements) != n // cycles:  # the stream tiles the cycles: never short
        raise RuntimeError(f"{len(sink.measurements)} of {n // cycles} measurements finished")
    events = detector.Events.concatenate(sink.chunks) if sink.chunks else None
    return ChainResult(
        architectures=names,
        n_cycles=n,
        measurement_cycles=cycles,
        measurements=tuple(sink.measurements),
        counts_by_cause=None if sink.by_cause is None else dict(sink.by_cause),
        stats=stats,
        events=events,
        elapsed_s=dict(timer.elapsed_s),
    )
