"""Test targets: a plane at distance R with tilt and lateral offset, a corner cube, mesh files.

Targets are placed in the beam's frame: ``boresight`` origin and direction
(the instrument's exit pupil), ``e1`` the horizontal transverse axis.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from raycast.brdf import Brdf
from raycast.geometry import orthonormal_basis, unit
from raycast.scene import SceneObject
from spadbase.errors import SceneError, check_range

__all__ = ["plane_target", "corner_cube", "load_mesh"]


def _frame(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    b = unit(np.asarray(direction, dtype=np.float64))
    return (*orthonormal_basis(b), b)


def plane_target(
    distance_m: float,
    brdf: Brdf,
    *,
    origin: np.ndarray,
    direction: np.ndarray,
    tilt_rad: float = 0.0,
    offset_m: float = 0.0,
    size_m: float = 20.0,
    name: str = "target",
    material: str = "",
) -> SceneObject[trimesh.Trimesh]:
    """A square plane facing the instrument.

    Its centre lies at ``origin + distance_m * direction + offset_m * e1``; it is
    tilted by ``tilt_rad`` about the vertical axis through that centre (a
    rotation that keeps the centre, so the incidence angle of the boresight on
    the untilted-offset plane is the tilt).

    Parameters
    ----------
    distance_m : float
        Along the boresight, from the exit pupil [m].
    brdf : Brdf
    origin, direction : (3,) float
        Exit pupil centre [m] and boresight.
    tilt_rad : float
        Rotation about the plane's vertical axis [rad].
    offset_m : float
        Sideways shift of the plane's centre along e1 [m].
    size_m : float
        Side of the square [m].
    """
    check_range("target.distance_m", distance_m, 0.0, low_open=True)
    check_range("target.size_m", size_m, 0.0, low_open=True)
    e1, e2, b = _frame(direction)
    centre = np.asarray(origin, np.float64) + distance_m * b + offset_m * e1
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    u = c * e1 + s * b  # in-plane horizontal axis, tilted
    h = 0.5 * size_m
    corners = centre + np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) @ np.stack([u, e2])
    mesh = trimesh.Trimesh(vertices=corners, faces=[[0, 1, 2], [0, 2, 3]], process=False)
    return SceneObject(name, mesh, brdf, material or name)


def corner_cube(
    distance_m: float,
    reflectance: float,
    *,
    origin: np.ndarray,
    direction: np.ndarray,
    offset_m: float = 0.0,
    size_m: float = 0.05,
    name: str = "corner_cube",
) -> SceneObject[trimesh.Trimesh]:
    """A hollow corner-cube retroreflector of three perfect mirrors.

    Its apex sits at ``origin + distance_m * direction + offset_m * e1`` with its
    symmetry axis along the boresight; a beam entering it returns parallel to
    itself, displaced through the apex (by twice the apex's offset from the beam).
    """
    e1, e2, b = _frame(direction)
    apex = np.asarray(origin, np.float64) + distance_m * b + offset_m * e1
    # cube axes with (1, 1, 1) / sqrt(3) along -b (the cube opens towards the instrument)
    k = -b
    a1 = np.cross(k, e2)
    a1 /= np.linalg.norm(a1)
    a2 = np.cross(k, a1)
    axes = []
    for ang in (0.0, 2 * np.pi / 3, 4 * np.pi / 3):
        radial = np.cos(ang) * a1 + np.sin(ang) * a2
        axes.append(k / np.sqrt(3) + np.sqrt(2.0 / 3.0) * radial)
    vertices = [apex]
    faces = []
    for i in range(3):
        p, q = axes[i], axes[(i + 1) % 3]
        base = len(vertices)
        vertices += [apex + size_m * p, apex + size_m * (p + q), apex + size_m * q]
        faces += [[0, base, base + 1], [0, base + 1, base + 2]]
    mesh = trimesh.Trimesh(vertices=np.array(vertices), faces=faces, process=False)
    return SceneObject(name, mesh, Brdf(specular=reflectance), "mirror")


def load_mesh(
    path: str | Path, brdf: Brdf, *, name: str | None = None
) -> SceneObject[trimesh.Trimesh]:
    """Load a mesh file trimesh understands (glTF, OBJ, PLY, STL...) as one object.

    Raises
    ------
    SceneError
        If the file does not exist, does not parse or holds no triangles.
    """
    path = Path(path)
    if path.is_dir():
        raise SceneError(f"mesh file {path} is a folder, not a mesh file")
    if not path.is_file():
        raise SceneError(f"mesh file {path} does not exist")
    try:
        # unprocessed first: trimesh's processing drops faces with NaN vertices silently
        loaded = trimesh.load(path, force="mesh", process=False)
        if isinstance(loaded, trimesh.Trimesh):
            if not np.isfinite(np.asarray(loaded.vertices, dtype=np.float64)).all():
                raise SceneError(f"mesh file {path} has vertices that are not finite (NaN or inf)")
            loaded.process()  # what trimesh.load does by default (same arrays)
    except SceneError:
        raise
    except ImportError:  # trimesh's optional text-encoding guess: neither binary nor text
        kind = path.suffix.lstrip(".").upper() or "mesh"
        raise SceneError(
            f"mesh file {path} does not parse: neither a binary nor a text {kind} file"
        ) from None
    except Exception as exc:  # trimesh raises many types for a corrupt file
        raise SceneError(f"mesh file {path} does not parse ({type(exc).__name__}: {exc})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise SceneError(f"mesh file {path} holds no triangles")
    return SceneObject(name or path.stem, loaded, brdf, name or path.stem)
