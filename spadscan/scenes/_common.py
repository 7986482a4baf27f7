"""Shared pieces of the scenes catalogue: the bundle, material -> BRDF, multi-material objects."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from optics.materials import MATERIALS
from raycast.brdf import Brdf
from raycast.scene import Scene, SceneObject
from spadbase.errors import SceneError

if TYPE_CHECKING:
    import trimesh

__all__ = ["SceneBundle", "brdf_of", "make_object", "one_line", "bundle", "rotation_matrix"]


@dataclass(frozen=True, eq=False)
class SceneBundle:
    """A loaded scene and what the reports need to name its objects.

    Attributes
    ----------
    name : str
        ``"street"``, ``"lab"``, or the stem of the scene file / folder.
    scene : raycast.scene.Scene
        The objects, traced with the ``threads`` given to :func:`load_scene`.
    object_names : tuple of str
        ``object_names[i]`` names object id ``i`` (``Hits.object_id``, ``Truth.object_id``).
    source : str
        ``"built-in"`` or the resolved path of the file or folder loaded.
    """

    name: str
    scene: Scene
    object_names: tuple[str, ...]
    source: str


def one_line(text: object, limit: int = 200) -> str:
    """``text`` with its whitespace collapsed to single spaces, cut to ``limit`` characters."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


@cache
def _brdf(material: str) -> Brdf:
    return Brdf(**MATERIALS[material].brdf_kwargs())


def brdf_of(material: str) -> Brdf:
    """The ``raycast`` BRDF of the ``optics.materials`` row called ``material`` (shared, frozen).

    Raises
    ------
    SceneError
        If ``material`` is not a key of :data:`optics.materials.MATERIALS`.
    """
    if not isinstance(material, str) or material not in MATERIALS:
        raise SceneError(
            one_line(
                f"material {material!r} is unknown; valid materials: {', '.join(MATERIALS)}", 1000
            )
        )
    return _brdf(material)


def make_object(
    name: str, parts: Sequence[tuple[trimesh.Trimesh, str]]
) -> SceneObject[trimesh.Trimesh]:
    """One scene object from ``(mesh, material)`` parts: one BRDF per face if they differ."""
    meshes = [m for m, _ in parts]
    if len(meshes) == 1:
        mesh = meshes[0]
    else:  # plain stacking in part order (trimesh.util.concatenate also merges visuals: slow)
        import trimesh  # here, not at the top: a cached built-in scene needs none (_cache)

        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        mesh = trimesh.Trimesh(
            vertices=np.concatenate([np.asarray(m.vertices, np.float64) for m in meshes]),
            faces=np.concatenate(
                [np.asarray(m.faces) + o for m, o in zip(meshes, offsets, strict=True)]
            ),
            process=False,
        )
    materials = [mat for _, mat in parts]
    if len(set(materials)) == 1:
        return SceneObject(name, mesh, brdf_of(materials[0]), materials[0])
    per_face: list[str] = []
    for m, mat in parts:
        per_face.extend([mat] * len(m.faces))
    return SceneObject(name, mesh, tuple(brdf_of(m) for m in per_face), tuple(per_face))


def bundle(name: str, objects: Sequence[SceneObject], source: str, threads: int) -> SceneBundle:
    """A :class:`SceneBundle` of ``objects`` (non-empty) traced with ``threads``."""
    if not objects:
        raise SceneError(f"scene {source} holds no triangles")
    objects = tuple(objects)
    return SceneBundle(
        name, Scene(objects, threads=threads), tuple(o.name for o in objects), source
    )


def rotation_matrix(rotation_deg: Sequence[float]) -> np.ndarray:
    """``R = Rz Ry Rx`` for rotations (rx, ry, rz) in degrees about the fixed x, y, z axes."""
    rx, ry, rz = (math.radians(float(a)) for a in rotation_deg)
    cx, sx, cy, sy, cz, sz = (
        math.cos(rx),
        math.sin(rx),
        math.cos(ry),
        math.sin(ry),
        math.cos(rz),
        math.sin(rz),
    )
    r_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    r_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    r_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return r_z @ r_y @ r_x
