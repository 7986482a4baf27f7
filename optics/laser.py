"""The pulsed laser: pulse energy, photon count and temporal pulse shape.

Pulse energy is average power over repetition rate; the photon energy is
h c / lambda (docs/architecture.md, Baseline physics). Time zero of a laser cycle is the centre of
the pulse.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

from optics.pulse import PULSE_SHAPES, get_pulse_shape
from spadbase.constants import C_M_S, H_J_S
from spadbase.errors import ConfigError, check_range

__all__ = ["LaserParams", "PULSE_SHAPES"]


@dataclass(frozen=True, kw_only=True)
class LaserParams:
    """Laser source parameters ([laser] section).

    Attributes
    ----------
    wavelength_m : float
        Emission wavelength [m].
    avg_power_w : float
        Average optical power leaving the instrument [W].
    rep_rate_hz : float
        Pulse repetition rate [1/s].
    pulse_fwhm_s : float
        Full width at half maximum of the pulse (width for ``rectangular``) [s].
    pulse_shape : {"gaussian", "rectangular", "gaussian_exp_tail"}
        Temporal pulse shape.
    divergence_rad : float
        1/e^2 half-angle of the Gaussian beam [rad].
    beam_waist_m : float
        1/e^2 radius of the beam where it leaves the instrument [m].
    tail_fraction : float
        Energy fraction in the exponential tail; a non-ideality, 0 by default.
        Non-zero only with ``pulse_shape = "gaussian_exp_tail"`` [-].
    tail_tau_s : float
        Time constant of the exponential tail (> 0 when ``tail_fraction > 0``) [s].
    fan_angle_rad : float
        Full fan angle of a line laser along the column (0 for a spot beam) [rad].
    illumination_fov_x_rad, illumination_fov_y_rad : float
        Full angles of a flash emitter's field of illumination, uniform in
        tangent (``raycast.beam.FlashBeam``), along the receiver's sensor u and
        v axes; 0 (both) for a spot or line beam [rad].
    """

    wavelength_m: float
    avg_power_w: float
    rep_rate_hz: float
    pulse_fwhm_s: float
    pulse_shape: Literal["gaussian", "rectangular", "gaussian_exp_tail"]
    divergence_rad: float
    beam_waist_m: float
    tail_fraction: float = 0.0
    tail_tau_s: float = 0.0
    fan_angle_rad: float = 0.0
    illumination_fov_x_rad: float = 0.0
    illumination_fov_y_rad: float = 0.0

    def __post_init__(self) -> None:
        check_range("laser.wavelength_m", self.wavelength_m, 200e-9, 2e-6)
        check_range("laser.avg_power_w", self.avg_power_w, 0.0)
        check_range("laser.rep_rate_hz", self.rep_rate_hz, 0.0, low_open=True)
        check_range("laser.pulse_fwhm_s", self.pulse_fwhm_s, 0.0, low_open=True)
        check_range("laser.divergence_rad", self.divergence_rad, 0.0, 0.5)
        check_range("laser.beam_waist_m", self.beam_waist_m, 0.0, 0.1)
        check_range("laser.tail_fraction", self.tail_fraction, 0.0, 1.0)
        check_range("laser.tail_tau_s", self.tail_tau_s, 0.0)
        check_range("laser.fan_angle_rad", self.fan_angle_rad, 0.0, 3.0)
        check_range("laser.illumination_fov_x_rad", self.illumination_fov_x_rad, 0.0, 3.0)
        check_range("laser.illumination_fov_y_rad", self.illumination_fov_y_rad, 0.0, 3.0)
        if (self.illumination_fov_x_rad > 0.0) != (self.illumination_fov_y_rad > 0.0):
            raise ConfigError(
                "laser.illumination_fov_x_rad and laser.illumination_fov_y_rad: a flash needs "
                "both full angles > 0 (or both 0 for a spot or line beam)"
            )
        if self.is_flash and self.fan_angle_rad > 0.0:
            raise ConfigError(
                "laser.fan_angle_rad and laser.illumination_fov_*_rad: a line laser or a flash, "
                "not both"
            )
        check_range("laser.pulse_fwhm_s", self.pulse_fwhm_s, high=self.period_s)
        get_pulse_shape(self.pulse_shape)
        # The tail belongs to one shape only: never ignore a value the user set.
        tailed = self.pulse_shape == "gaussian_exp_tail"
        if not tailed and (self.tail_fraction or self.tail_tau_s):
            raise ConfigError(
                f"laser.tail_fraction / laser.tail_tau_s need "
                f"laser.pulse_shape = 'gaussian_exp_tail' (got {self.pulse_shape!r})"
            )
        if self.tail_fraction > 0.0:
            check_range("laser.tail_tau_s", self.tail_tau_s, 0.0, low_open=True)

    @property
    def is_flash(self) -> bool:
        """A flash emitter (``illumination_fov_*_rad`` > 0) rather than a spot or a line."""
        return self.illumination_fov_x_rad > 0.0

    @cached_property
    def period_s(self) -> float:
        """Laser cycle period 1 / PRR [s]."""
        return 1.0 / self.rep_rate_hz

    @cached_property
    def pulse_energy_j(self) -> float:
        """Energy per pulse, avg power / PRR [J]."""
        return self.avg_power_w / self.rep_rate_hz

    @cached_property
    def photon_energy_j(self) -> float:
        """Photon energy h c / lambda [J]."""
        return H_J_S * C_M_S / self.wavelength_m

    @cached_property
    def photons_per_pulse(self) -> float:
        """Photons per transmitted pulse [-]."""
        return self.pulse_energy_j / self.photon_energy_j
