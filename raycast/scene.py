"""Scenes: triangle meshes with a BRDF per mesh or per face, traced with Embree.

``Scene`` is a cached facade: the Embree scene is built on first use and dropped
when pickled. Hit points are recomputed in float64 from the hit face's plane,
``x = o + t d`` with ``t = (p0 - o) . n / (d . n)``, so float32 tracing costs
no precision at 200 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Generic, NamedTuple, Protocol

import numpy as np
from typing_extensions import TypeVar

from raycast.brdf import Brdf

if TYPE_CHECKING:
    from raycast._embree import EmbreeScene

__all__ = ["SceneObject", "Scene", "Hits", "TriangleMesh"]


class TriangleMesh(Protocol):
    """What a :class:`Scene` reads of a mesh: a ``trimesh.Trimesh`` has it, and so has
    the built-in scenes' cached ``spadscan.scenes._cache.MeshArrays``.

    Attributes
    ----------
    vertices : (n, 3) float array [m]
    faces : (m, 3) int array
        Vertex indices of each triangle.
    face_normals : (m, 3) float array
        Unit normal of each face.
    triangles : (m, 3, 3) float array [m]
        The corners of each face, ``vertices[faces]``.
    """

    @property
    def vertices(self) -> np.ndarray: ...

    @property
    def faces(self) -> np.ndarray: ...

    @property
    def face_normals(self) -> np.ndarray: ...

    @property
    def triangles(self) -> np.ndarray: ...


# the mesh's type: ``SceneObject[trimesh.Trimesh]`` where a caller needs trimesh's methods
# (a mesh file, a Virtual KITTI frame); a bare ``SceneObject`` promises a TriangleMesh only
M = TypeVar("M", bound=TriangleMesh, default=TriangleMesh, covariant=True)


@dataclass(frozen=True, eq=False)
class SceneObject(Generic[M]):
    """One mesh of a scene.

    Attributes
    ----------
    name : str
        Object name (also the material's name in reports unless ``material`` is set).
    mesh : TriangleMesh
        Geometry in the world frame [m]: a ``trimesh.Trimesh``, or the arrays of one
        (:class:`TriangleMesh`).
    brdf : Brdf or sequence of Brdf
        One BRDF for the whole mesh, or one per face.
    material : str or sequence of str
        Material name(s), for the truth and reports.
    """

    name: str
    mesh: M
    brdf: Brdf | tuple[Brdf, ...]
    material: str | tuple[str, ...] = ""


class Hits(NamedTuple):
    """First scene hit of each ray (arrays of length n)."""

    hit: np.ndarray  # (n,) bool
    t: np.ndarray  # (n,) float64 [m], inf for a miss
    point: np.ndarray  # (n, 3) float64 [m]
    normal: np.ndarray  # (n, 3) float64, unit, facing the incoming ray
    face: np.ndarray  # (n,) int, global face index, -1 for a miss
    object_id: np.ndarray  # (n,) int, -1 for a miss


@dataclass(eq=False)
class Scene:
    """A set of :class:`SceneObject` traced as one Embree scene.

    Parameters
    ----------
    objects : sequence of SceneObject
    threads : int
        Threads per Embree query (0 = one per core).
    """

    objects: tuple[SceneObject, ...]
    threads: int = 0

    def __post_init__(self) -> None:
        self.objects = tuple(self.objects)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for key in ("embree", "face_offset", "_faces", "packed_faces"):
            state.pop(key, None)
        return state

    @cached_property
    def embree(self) -> EmbreeScene:
        from raycast._embree import EmbreeScene

        return EmbreeScene([(o.mesh.vertices, o.mesh.faces) for o in self.objects], self.threads)

    @cached_property
    def face_offset(self) -> np.ndarray:
        """(n_objects + 1,) int: first global face index of each object."""
        return np.concatenate([[0], np.cumsum([len(o.mesh.faces) for o in self.objects])])

    @cached_property
    def _faces(self) -> dict[str, np.ndarray]:
        """Per-face arrays over all objects: plane, normal, BRDF parts, object id."""
        normals, p0, obj, parts = [], [], [], []
        mats: list[str] = []
        for i, o in enumerate(self.objects):
            n_f = len(o.mesh.faces)
            normals.append(np.asarray(o.mesh.face_normals, dtype=np.float64))
            p0.append(np.asarray(o.mesh.triangles[:, 0], dtype=np.float64))
            obj.append(np.full(n_f, i))
            brdfs = o.brdf if isinstance(o.brdf, tuple) else (o.brdf,) * n_f
            if len(brdfs) != n_f:
                raise ValueError(f"object {o.name!r}: {len(brdfs)} BRDFs for {n_f} faces")
            parts.append(
                np.array([(b.diffuse, b.specular, b.gloss_exponent, b.retro) for b in brdfs])
            )
            names = o.material if isinstance(o.material, tuple) else (o.material or o.name,) * n_f
            mats.extend(names)
        stacked = np.concatenate(parts)
        return {
            "normal": np.concatenate(normals),
            "p0": np.concatenate(p0),
            "object": np.concatenate(obj),
            "diffuse": stacked[:, 0],
            "specular": stacked[:, 1],
            "gloss": stacked[:, 2],
            "retro": stacked[:, 3],
            "material": np.array(mats, dtype=object),
        }

    def face_property(self, name: str, face: np.ndarray) -> np.ndarray:
        """Per-face array ``name`` (diffuse, specular, gloss, retro, material...) at ``face``."""
        values = self._faces[name]
        out = values[np.maximum(face, 0)]
        if out.dtype == object:
            out = np.where(face >= 0, out, "")
        else:
            out = np.where(face >= 0, out, 0)
        return out

    @cached_property
    def packed_faces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-geometry face offsets, face normals, first vertices and BRDF parts
        (diffuse, specular, gloss, retro) as contiguous arrays for the kernels."""
        f = self._faces
        parts = np.stack([f["diffuse"], f["specular"], f["gloss"], f["retro"]], axis=1)
        return (
            np.ascontiguousarray(self.face_offset, dtype=np.int64),
            np.ascontiguousarray(f["normal"]),
            np.ascontiguousarray(f["p0"]),
            np.ascontiguousarray(parts),
        )

    @property
    def has_mirror(self) -> bool:
        """True if any face has a perfect-mirror specular part."""
        f = self._faces
        return bool(np.any((f["specular"] > 0) & np.isinf(f["gloss"])))

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """First hit of each ray, recomputed in float64 on the hit face's plane."""
        geom, prim, _t32 = self.embree.intersect(origins, directions)
        hit = geom >= 0
        face = np.where(hit, self.face_offset[np.maximum(geom, 0)] + prim, -1)
        n = len(origins)
        t = np.full(n, np.inf)
        point = np.full((n, 3), np.nan)
        normal = np.zeros((n, 3))
        if hit.any():
            f = face[hit]
            nf = self._faces["normal"][f]
            o, d = origins[hit], directions[hit]
            denom = np.einsum("ij,ij->i", d, nf)
            t_hit = np.einsum("ij,ij->i", self._faces["p0"][f] - o, nf) / denom
            t[hit] = t_hit
            point[hit] = o + t_hit[:, None] * d
            normal[hit] = np.where((denom > 0)[:, None], -nf, nf)
        obj = np.where(hit, self._faces["object"][np.maximum(face, 0)], -1)
        return Hits(hit, t, point, normal, face, obj)

    def occluded(
        self, origins: np.ndarray, directions: np.ndarray, max_dist_m: np.ndarray
    ) -> np.ndarray:
        """(n,) bool: True where scene geometry blocks the ray before ``max_dist_m``."""
        return self.embree.occluded(origins, directions, max_dist_m)
