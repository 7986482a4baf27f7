"""Instrument non-idealities seen in measured data (all off by default).

- internal reflections (stray light): returns at fixed delays inside the
  instrument, each with its own power ratio;
- a ghost: an inter-reflection that repeats every return after a fixed extra
  delay at a fraction of its power (cf. the lens inter-reflection ~1.26 ns after
  the main peak in the measured IRFs of data/real/wisc_irf).

And the two nuisances that ``spadscan calibrate`` fits (issue 12), so that a
calibrated config carries them (identity by default):

- ``background_scale``: the ambient photon rate of every SPAD times this
  factor (the coupling of ambient light the tracer does not get right: stray
  paths, filter leakage); the dark count rate is not scaled;
- ``time_offset_s``: every laser sample (return, stray light, ghost) arrives
  this much later, relative to the converters' bins (a trigger or cable delay).
"""

from __future__ import annotations

from dataclasses import dataclass

from spadbase.errors import ConfigError, check_range

__all__ = ["InstrumentParams"]


@dataclass(frozen=True, kw_only=True)
class InstrumentParams:
    """Instrument non-idealities ([instrument] section).

    Attributes
    ----------
    stray_delays_s : tuple of float
        Delays of the internal reflections after the pulse centre [s].
    stray_power_ratios : tuple of float
        Energy on the macro-pixel / transmitted energy, one per delay [-].
    ghost_delay_s : float
        Extra delay of the ghost after each return [s].
    ghost_fraction : float
        Ghost energy as a fraction of the return's, 0-2 [-].
    background_scale : float
        Factor on the ambient photon rate of every SPAD [-] (1: as traced).
    time_offset_s : float
        Delay added to every laser sample's arrival, either sign [s] (0: none).
    """

    stray_delays_s: tuple[float, ...] = ()
    stray_power_ratios: tuple[float, ...] = ()
    ghost_delay_s: float = 0.0
    ghost_fraction: float = 0.0
    background_scale: float = 1.0
    time_offset_s: float = 0.0

    def __post_init__(self) -> None:
        if len(self.stray_delays_s) != len(self.stray_power_ratios):
            raise ConfigError(
                "instrument.stray_power_ratios must have one value per instrument.stray_delays_s"
            )
        for i, (d, p) in enumerate(zip(self.stray_delays_s, self.stray_power_ratios, strict=True)):
            check_range(f"instrument.stray_delays_s[{i}]", d, 0.0)
            check_range(f"instrument.stray_power_ratios[{i}]", p, 0.0, 1.0)
        check_range("instrument.ghost_delay_s", self.ghost_delay_s, 0.0)
        # up to 2: a second path may carry more than the first (the WISC irf's second
        # lobe fits 1.07 x); calibrate's ghost ratio has the same limit
        check_range("instrument.ghost_fraction", self.ghost_fraction, 0.0, 2.0)
        check_range("instrument.background_scale", self.background_scale, 0.0)
        check_range("instrument.time_offset_s", self.time_offset_s, -1.0, 1.0)
