r"""The outgoing light: a Gaussian spot, a line laser, or the wide emitter of a flash sensor.

Position and angle are independent Gaussians at the exit pupil: 1/e^2 radius
:math:`w_0` and 1/e^2 half-angle :math:`\theta`. Their variances add along the
beam, so at distance :math:`z` the fluence (energy per unit area across the
beam, per unit transmitted energy) is

.. math::

    F(r, z) = \frac{2}{\pi w(z)^2} \exp\!\left(-\frac{2 r^2}{w(z)^2}\right),
    \qquad w(z)^2 = w_0^2 + \theta^2 z^2 ,

the far-field form of a Gaussian beam of divergence :math:`\theta`
(A. E. Siegman, *Lasers*, 1986, ch. 17, with :math:`\theta = M^2 \lambda / \pi w_0`).

A **line laser** (the automotive system's vertical line, Table I) is Gaussian
across the line and uniform along it, in tangent space, over a full fan angle
:math:`2\phi`: with :math:`u, v, z` the coordinates across the line, along it
and along the axis, the energy per unit area on the plane :math:`z` = const is

.. math::

    F_z = \sqrt{\frac{2}{\pi}} \frac{1}{w(z)} e^{-2u^2 / w(z)^2}
          \cdot \frac{\mathbb 1[|v| \le z \tan\phi]}{2 z \tan\phi} ,

and across the ray through the point, at distance :math:`r` from the emitter,
:math:`F = F_z\, r / z` (the bundle meets the plane obliquely by
:math:`\cos\alpha = z / r`). The top-hat edge is an idealisation of a
diffractive or Powell-lens line generator, whose measured profiles are flat
to a few per cent with edges a few tenths of a degree wide.

A **flash** (the wide VCSEL emitter of a multizone sensor such as the ams
TMF8820, whose micro-lens array spreads the light over the whole field) is a
point source uniform in tangent space over a rectangle of full angles
:math:`2\alpha_x \times 2\alpha_y` (the field of illumination). With
:math:`u, v` along its axes, the energy per unit area on the plane :math:`z` =
const is then uniform,

.. math::

    F_z = \frac{\mathbb 1[|u| \le z \tan\alpha_x]\, \mathbb 1[|v| \le z \tan\alpha_y]}
               {4 z^2 \tan\alpha_x \tan\alpha_y} ,

and across the ray :math:`F = F_z\, r / z` as for the line. A real diffuser's
profile rolls off towards its edges by tens of per cent (vendors publish
"flat-top" profiles with soft shoulders); the top hat is the idealisation that
keeps the share of each zone a closed form. ``kernel_params`` packs any of the
three for the shading kernels (:func:`raycast._kernels.backward_bounce`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from raycast.geometry import Pose, orthonormal_basis, unit

__all__ = ["GaussianBeam", "LineBeam", "FlashBeam", "BEAM_GAUSSIAN", "BEAM_LINE", "BEAM_FLASH"]

BEAM_GAUSSIAN, BEAM_LINE, BEAM_FLASH = 0, 1, 2  # beam kinds of kernel_params


@dataclass(frozen=True, eq=False)
class GaussianBeam:
    """A Gaussian beam leaving the exit pupil.

    Attributes
    ----------
    origin : (3,) float
        Centre of the exit pupil [m].
    direction : (3,) float
        Unit propagation direction.
    waist_m : float
        1/e^2 radius at the exit pupil [m].
    divergence_rad : float
        1/e^2 half-angle [rad].
    """

    origin: np.ndarray
    direction: np.ndarray
    waist_m: float
    divergence_rad: float

    def transverse_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit axes across the beam (see :func:`raycast.geometry.orthonormal_basis`). Read-only."""
        return self._axes

    @cached_property
    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        # made once: np.cross costs ~0.1 ms a call, three per scan column before
        e1, e2 = orthonormal_basis(self.direction)
        e1.flags.writeable = e2.flags.writeable = False
        return e1, e2

    def fluence(self, points: np.ndarray) -> np.ndarray:
        """(n,) float: F at ``points`` (n, 3), per unit transmitted energy [1/m^2]."""
        rel = points - self.origin
        z = rel @ self.direction
        perp = rel - z[:, None] * self.direction  # no cancellation of |rel|^2 - z^2
        r2 = np.einsum("ij,ij->i", perp, perp)
        w2 = self.waist_m**2 + (self.divergence_rad * z) ** 2
        return np.where(z > 0, 2.0 / (np.pi * w2) * np.exp(-2.0 * r2 / w2), 0.0)

    def sample(self, n: int, *, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` rays of equal energy 1/n: origins (n, 3) on the pupil plane, unit directions."""
        e1, e2 = self.transverse_axes()
        pos = rng.normal(scale=0.5 * self.waist_m, size=(n, 2))
        ang = rng.normal(scale=0.5 * self.divergence_rad, size=(n, 2))
        o = self.origin + pos[:, :1] * e1 + pos[:, 1:] * e2
        d = self.direction + np.tan(ang[:, :1]) * e1 + np.tan(ang[:, 1:]) * e2
        return o, d / np.linalg.norm(d, axis=1, keepdims=True)

    def posed(self, pose: Pose) -> GaussianBeam:
        """The same beam with the instrument placed by ``pose``."""
        return GaussianBeam(
            pose.points(self.origin),
            pose.directions(self.direction),
            self.waist_m,
            self.divergence_rad,
        )

    def kernel_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(origin, direction, axes (2, 3), [kind, waist, divergence, tan phi])``."""
        axes = np.array(self.transverse_axes())
        par = np.array([BEAM_GAUSSIAN, self.waist_m, self.divergence_rad, 0.0])
        return self.origin, self.direction, axes, par


def _set_frame(beam: LineBeam | FlashBeam, axis: str) -> None:
    """On construction of a frozen beam: ``origin`` as float64, ``direction`` a unit
    vector, and the side ``axis`` made a unit vector perpendicular to it (Gram-Schmidt)."""
    d = unit(np.asarray(beam.direction, dtype=np.float64))
    a = np.asarray(getattr(beam, axis), dtype=np.float64)
    a = unit(a - (a @ d) * d)
    object.__setattr__(beam, "origin", np.asarray(beam.origin, dtype=np.float64))
    object.__setattr__(beam, "direction", d)
    object.__setattr__(beam, axis, a)


@dataclass(frozen=True, eq=False)
class LineBeam:
    r"""A line laser leaving the exit pupil (module docstring: :math:`F_z`).

    Attributes
    ----------
    origin : (3,) float
        Centre of the emitter's exit pupil [m].
    direction : (3,) float
        Unit propagation direction (centre of the line).
    fan_axis : (3,) float
        Unit direction along the line, perpendicular to ``direction``.
    waist_m : float
        1/e^2 half-width across the line at the exit pupil [m].
    divergence_rad : float
        1/e^2 half-angle across the line [rad].
    fan_angle_rad : float
        Full fan angle along the line, :math:`2\phi` [rad].
    """

    origin: np.ndarray
    direction: np.ndarray
    fan_axis: np.ndarray
    waist_m: float
    divergence_rad: float
    fan_angle_rad: float

    def __post_init__(self) -> None:
        _set_frame(self, "fan_axis")
        if not 0.0 < self.fan_angle_rad < np.pi:
            raise ValueError(f"fan_angle_rad = {self.fan_angle_rad!r} must lie in (0, pi)")

    @cached_property
    def cross_axis(self) -> np.ndarray:
        """Unit direction across the line, ``fan_axis x direction``. Read-only."""
        # np.cross's products and differences, written out (np.cross of two 3-vectors
        # costs ~30 us of argument handling, once per scan column)
        (a0, a1, a2), (b0, b1, b2) = self.fan_axis.tolist(), self.direction.tolist()
        axis = np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
        axis.flags.writeable = False
        return axis

    @property
    def fan_tan(self) -> float:
        r""":math:`\tan\phi`, half the fan in tangent space [-]."""
        return float(np.tan(0.5 * self.fan_angle_rad))

    def fluence(self, points: np.ndarray) -> np.ndarray:
        """(n,) float: F across the ray at ``points`` (n, 3), per unit energy [1/m^2]."""
        rel = points - self.origin
        z = rel @ self.direction
        u = rel @ self.cross_axis
        v = rel @ self.fan_axis
        r = np.linalg.norm(rel, axis=1)
        w2 = self.waist_m**2 + (self.divergence_rad * z) ** 2
        zs = np.where(z > 0, z, 1.0)
        inside = (z > 0) & (np.abs(v) <= zs * self.fan_tan)
        f_z = np.sqrt(2.0 / np.pi / w2) * np.exp(-2.0 * u * u / w2) / (2.0 * zs * self.fan_tan)
        return np.where(inside, f_z * r / zs, 0.0)

    def sample(self, n: int, *, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` rays of equal energy 1/n: Gaussian across the line, uniform in tangent along it."""
        pos = rng.normal(scale=0.5 * self.waist_m, size=(n, 1))
        ang = rng.normal(scale=0.5 * self.divergence_rad, size=(n, 1))
        tv = rng.uniform(-self.fan_tan, self.fan_tan, size=(n, 1))
        o = self.origin + pos * self.cross_axis
        d = self.direction + np.tan(ang) * self.cross_axis + tv * self.fan_axis
        return o, d / np.linalg.norm(d, axis=1, keepdims=True)

    def posed(self, pose: Pose) -> LineBeam:
        """The same line with the instrument placed by ``pose``."""
        return LineBeam(
            pose.points(self.origin),
            pose.directions(self.direction),
            pose.directions(self.fan_axis),
            self.waist_m,
            self.divergence_rad,
            self.fan_angle_rad,
        )

    def kernel_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(origin, direction, axes (2, 3) = (across, along), [kind, waist, divergence,
        tan phi])``."""
        axes = np.array([self.cross_axis, self.fan_axis])
        par = np.array([BEAM_LINE, self.waist_m, self.divergence_rad, self.fan_tan])
        return self.origin, self.direction, axes, par


@dataclass(frozen=True, eq=False)
class FlashBeam:
    r"""A flash emitter: a point source uniform in tangent over its field of illumination.

    Module docstring: :math:`F_z`. The energy through the rectangle
    :math:`|t_u| \le \tan\alpha_x, |t_v| \le \tan\alpha_y` of tangent space is 1.

    Attributes
    ----------
    origin : (3,) float
        The emitter (its exit pupil, taken as a point) [m].
    direction : (3,) float
        Unit axis of the field of illumination.
    x_axis : (3,) float
        Unit direction of the field's first side, perpendicular to ``direction``
        (made so on construction); the second is ``direction x x_axis``.
    fov_x_rad, fov_y_rad : float
        Full angles of the field of illumination along the two sides [rad], in (0, pi).
    """

    origin: np.ndarray
    direction: np.ndarray
    x_axis: np.ndarray
    fov_x_rad: float
    fov_y_rad: float

    def __post_init__(self) -> None:
        _set_frame(self, "x_axis")
        for name in ("fov_x_rad", "fov_y_rad"):
            value = getattr(self, name)
            if not 0.0 < value < np.pi:
                raise ValueError(f"{name} = {value!r} must lie in (0, pi)")

    @classmethod
    def at(cls, beam: GaussianBeam, fov_x_rad: float, fov_y_rad: float) -> FlashBeam:
        """A flash from the exit pupil of ``beam``, its sides along the beam's transverse axes."""
        e1, _e2 = beam.transverse_axes()
        return cls(beam.origin, beam.direction, e1, fov_x_rad, fov_y_rad)

    @cached_property
    def y_axis(self) -> np.ndarray:
        """Unit direction of the field's second side, ``direction x x_axis``. Read-only."""
        axis = np.cross(self.direction, self.x_axis)
        axis.flags.writeable = False
        return axis

    @property
    def tan_half(self) -> tuple[float, float]:
        r""":math:`(\tan\alpha_x, \tan\alpha_y)`, the half-field in tangent [-]."""
        return float(np.tan(0.5 * self.fov_x_rad)), float(np.tan(0.5 * self.fov_y_rad))

    def fluence(self, points: np.ndarray) -> np.ndarray:
        """(n,) float: F across the ray at ``points`` (n, 3), per unit energy [1/m^2]."""
        tx, ty = self.tan_half
        rel = points - self.origin
        z = rel @ self.direction
        u = rel @ self.x_axis
        v = rel @ self.y_axis
        r = np.linalg.norm(rel, axis=1)
        zs = np.where(z > 0, z, 1.0)
        inside = (z > 0) & (np.abs(u) <= zs * tx) & (np.abs(v) <= zs * ty)
        return np.where(inside, r / (4.0 * tx * ty * zs**3), 0.0)

    def sample(self, n: int, *, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` rays of equal energy 1/n from the origin, uniform in tangent over the field."""
        tx, ty = self.tan_half
        t = rng.uniform(-1.0, 1.0, size=(n, 2)) * np.array([tx, ty])
        d = self.direction + t[:, :1] * self.x_axis + t[:, 1:] * self.y_axis
        o = np.broadcast_to(self.origin, d.shape).copy()
        return o, d / np.linalg.norm(d, axis=1, keepdims=True)

    def posed(self, pose: Pose) -> FlashBeam:
        """The same flash with the instrument placed by ``pose``."""
        return FlashBeam(
            pose.points(self.origin),
            pose.directions(self.direction),
            pose.directions(self.x_axis),
            self.fov_x_rad,
            self.fov_y_rad,
        )

    def kernel_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(origin, direction, axes (2, 3) = (x, y), [kind, tan alpha_x, tan alpha_y, 0])``."""
        axes = np.array([self.x_axis, self.y_axis])
        tx, ty = self.tan_half
        par = np.array([BEAM_FLASH, tx, ty, 0.0])
        return self.origin, self.direction, axes, par
