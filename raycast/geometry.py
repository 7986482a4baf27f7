"""Small vector helpers shared by the geometry modules, and the instrument ``Pose``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Pose", "orthonormal_basis", "unit"]


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 3) scaled to unit length along the last axis."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def orthonormal_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``e1, e2`` with ``(e1, e2, axis)`` right-handed and orthonormal.

    ``e1`` is horizontal (perpendicular to world ``y``) unless ``axis`` is
    nearly vertical, in which case it is perpendicular to world ``x``.
    """
    a = unit(np.asarray(axis, dtype=np.float64))
    helper = np.array([0.0, 1.0, 0.0]) if abs(a[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = unit(np.cross(helper, a))
    return e1, np.cross(a, e1)


_EYE = np.eye(3)
_ORTHONORMAL_TOL = 1e-12 + 1e-5 * _EYE  # np.allclose's atol + rtol |I|, elementwise


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid placement of the instrument in the scene: ``x_scene = R x_inst + t``.

    Attributes
    ----------
    rotation : (3, 3) float
        Proper rotation matrix ``R`` (instrument axes as its columns, in scene axes).
    translation_m : (3,) float
        Instrument origin in the scene [m].
    """

    rotation: np.ndarray
    translation_m: np.ndarray

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation_m, dtype=np.float64)
        if r.shape != (3, 3) or t.shape != (3,):
            raise ValueError("Pose needs a (3, 3) rotation and a (3,) translation")
        # np.allclose(r @ r.T, I, atol=1e-12) written out (|a - b| <= atol + rtol |b|, rtol =
        # 1e-5, NaN failing it): allclose's argument handling took ~30 us per scan column
        if not bool((np.abs(r @ r.T - _EYE) <= _ORTHONORMAL_TOL).all()) or np.linalg.det(r) < 0:
            raise ValueError("Pose.rotation must be a proper rotation matrix")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_m", t)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def azimuth_elevation(
        cls, azimuth_rad: float, elevation_rad: float = 0.0, translation_m: np.ndarray | None = None
    ) -> Pose:
        r"""Boresight (+z) turned by ``azimuth_rad`` to +x, then by ``elevation_rad`` up.

        Scene axes are the camera convention of ``docs/scenes.md`` (+x right,
        +y down, +z forward), so

        .. math:: R = R_y(a) R_x(e), \quad R\,\hat z =
                  (\sin a \cos e,\; -\sin e,\; \cos a \cos e).
        """
        ca, sa = np.cos(azimuth_rad), np.sin(azimuth_rad)
        ce, se = np.cos(elevation_rad), np.sin(elevation_rad)
        r_y = np.array([[ca, 0.0, sa], [0.0, 1.0, 0.0], [-sa, 0.0, ca]])
        r_x = np.array([[1.0, 0.0, 0.0], [0.0, ce, -se], [0.0, se, ce]])
        t = np.zeros(3) if translation_m is None else translation_m
        return cls(r_y @ r_x, t)

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.rotation, np.eye(3)) and not np.any(self.translation_m))

    def points(self, x: np.ndarray) -> np.ndarray:
        """Instrument-frame points (n, 3) or (3,) -> scene frame."""
        y = x @ self.rotation.T
        if y.ndim != 2:
            return y + self.translation_m
        # y + t, added column by column into y (a new array): the same sums, without
        # numpy's broadcast of a (3,) row over n rows (~8 ns per row, ~2 here)
        t = self.translation_m
        for k in range(y.shape[1]):
            column = y[:, k]
            column += t[k]
        return y

    def directions(self, d: np.ndarray) -> np.ndarray:
        """Instrument-frame directions -> scene frame."""
        return d @ self.rotation.T

    def inverse_points(self, x: np.ndarray) -> np.ndarray:
        """Scene-frame points -> instrument frame."""
        return (x - self.translation_m) @ self.rotation

    def inverse_directions(self, d: np.ndarray) -> np.ndarray:
        """Scene-frame directions -> instrument frame."""
        return d @ self.rotation
