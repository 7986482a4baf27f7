"""Scene files: a scene TOML that points at a mesh file (or a Virtual KITTI frame), bare meshes.

A scene TOML (paths relative to the TOML)::

    mesh = "car.glb"              # or: vkitti = "Scene01/clone" (see spadscan.scenes.vkitti)
    default = "concrete"          # optional: material of parts no name maps
    [materials]                   # mesh node / mesh / material name -> optics.materials key
    Body = "car_paint_red"
    Windows = "glass"
    [transform]                   # optional, applied after the file's own node transforms
    scale = 1.0                   # uniform, first
    rotation_deg = [180, 0, 0]    # then about the fixed x, y, z axes (R = Rz Ry Rx)
    translation_m = [0, 0, 20]    # last

Every part of the mesh file (a glTF node, an OBJ material group, the one mesh
of a PLY/STL) becomes one scene object. Its material is looked up by, in
this order, its node name, its mesh (geometry) name, its material name and,
for a file of one part, the file stem: first in ``[materials]``, then as a
material key of ``optics.materials`` itself, then ``default``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import trimesh

from optics.materials import MATERIALS
from raycast.scene import SceneObject
from spadbase.errors import SceneError
from spadscan.scenes._common import brdf_of, one_line, rotation_matrix

__all__ = ["MESH_SUFFIXES", "read_scene_toml", "load_mesh_objects", "Transform", "SceneToml"]

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")

_MESH_KEYS = {"mesh", "default", "materials", "transform"}
_VKITTI_KEYS = {
    "vkitti",
    "frame",
    "camera",
    "stride",
    "min_plane_distance_m",
    "edge_depth_ratio",
    "default",
    "materials",
    "transform",
}
_TRANSFORM_KEYS = {"scale", "rotation_deg", "translation_m"}


class Transform:
    """``x -> T + R (s x)``: scale, then rotation, then translation (4 x 4 ``matrix``)."""

    def __init__(
        self,
        scale: float = 1.0,
        rotation_deg: tuple[float, ...] = (0.0, 0.0, 0.0),
        translation_m: tuple[float, ...] = (0.0, 0.0, 0.0),
    ) -> None:
        self.matrix = np.eye(4)
        self.matrix[:3, :3] = rotation_matrix(rotation_deg) * scale
        self.matrix[:3, 3] = translation_m

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.matrix, np.eye(4)))


class SceneToml:
    """A parsed and checked scene TOML (see the module docstring)."""

    def __init__(self, path: Path, data: Mapping[str, Any]) -> None:
        self.path = path
        self.data = data
        self.materials: dict[str, str] = dict(data.get("materials", {}))
        self.default: str | None = data.get("default")
        self.transform: Transform = data["transform"]

    def file(self, key: str) -> Path:
        """The path under ``key``, resolved relative to the TOML."""
        return (self.path.parent / self.data[key]).resolve()


def _fail(path: Path, what: str) -> SceneError:
    return SceneError(one_line(f"scene file {path}: {what}", 1000))


def _number(
    path: Path, key: str, value: object, *, integer: bool = False, low: float | None = None
) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or (integer and not isinstance(value, int))
        or not math.isfinite(value)
    ):
        kind = "an integer" if integer else "a number"
        raise _fail(path, f"{key} = {value!r} must be {kind}")
    if low is not None and value < low:
        raise _fail(path, f"{key} = {value!r} must be >= {low:g}")
    return value


def _material_name(path: Path, key: str, value: object) -> str:
    if not isinstance(value, str) or value not in MATERIALS:
        raise _fail(
            path, f"{key} = {value!r} is not a material; valid materials: {', '.join(MATERIALS)}"
        )
    return value


def read_scene_toml(path: Path) -> SceneToml:
    """Parse and check a scene TOML; SceneError names the file and the key at fault."""
    if not path.is_file():
        raise SceneError(f"scene file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise _fail(path, f"does not parse as TOML ({exc})") from None
    kinds = [k for k in ("mesh", "vkitti") if k in data]
    if len(kinds) != 1:
        raise _fail(
            path,
            "needs exactly one of 'mesh' (a mesh file) or 'vkitti' (a Virtual KITTI frame folder)",
        )
    allowed = _MESH_KEYS if kinds[0] == "mesh" else _VKITTI_KEYS
    for key in data:
        if key not in allowed:
            raise _fail(path, f"unknown key {key!r}; allowed keys: {', '.join(sorted(allowed))}")
    if not isinstance(data[kinds[0]], str) or not data[kinds[0]]:
        raise _fail(path, f"{kinds[0]} must be a path (a string)")
    if "default" in data:
        _material_name(path, "default", data["default"])
    materials = data.get("materials", {})
    if not isinstance(materials, dict):
        raise _fail(path, "[materials] must be a table of name = material")
    for name, value in materials.items():
        _material_name(path, f"[materials] {name}", value)
    transform = data.get("transform", {})
    if not isinstance(transform, dict):
        raise _fail(path, "[transform] must be a table")
    for key in transform:
        if key not in _TRANSFORM_KEYS:
            raise _fail(
                path,
                f"unknown key 'transform.{key}'; allowed keys: "
                f"{', '.join(sorted(_TRANSFORM_KEYS))}",
            )
    vectors = {}
    for key in ("rotation_deg", "translation_m"):
        value = transform.get(key, [0.0, 0.0, 0.0])
        if not isinstance(value, list) or len(value) != 3:
            raise _fail(path, f"transform.{key} = {value!r} must be a list of 3 numbers")
        vectors[key] = tuple(float(_number(path, f"transform.{key}", v)) for v in value)
    scale = _number(path, "transform.scale", transform.get("scale", 1.0))
    if scale <= 0:
        raise _fail(path, f"transform.scale = {scale!r} must be > 0")
    data = dict(data)
    data["transform"] = Transform(float(scale), vectors["rotation_deg"], vectors["translation_m"])
    for key, integer, low in (
        ("frame", True, 0),
        ("camera", True, 0),
        ("stride", True, 1),
        ("min_plane_distance_m", False, 0.0),
        ("edge_depth_ratio", False, 0.0),
    ):
        if key in data:
            _number(path, key, data[key], integer=integer, low=low)
    return SceneToml(path, data)


def _part_names(node: str, geometry: str, mesh: trimesh.Trimesh, stem: str | None) -> list[str]:
    material = getattr(getattr(mesh.visual, "material", None), "name", None)
    names = [node, geometry] + ([material] if material else []) + ([stem] if stem else [])
    return list(dict.fromkeys(n for n in names if n))


def load_mesh_objects(
    mesh_path: Path,
    *,
    materials: Mapping[str, str],
    default: str | None,
    transform: Transform,
    mapping_file: Path | None,
) -> list[SceneObject[trimesh.Trimesh]]:
    """One :class:`SceneObject` per part of a mesh file trimesh loads.

    Parameters
    ----------
    mesh_path : Path
        glTF/GLB, OBJ, PLY, STL or OFF file.
    materials, default
        Name -> material key, and the material of unmapped parts (None: an error).
    transform : Transform
        Applied after the file's node transforms.
    mapping_file : Path or None
        The TOML the mapping came from (named in errors).

    Raises
    ------
    SceneError
        File missing, not parsing or without triangles, or a part that no name maps.
    """
    where = f" (named in {mapping_file})" if mapping_file else ""
    if mesh_path.is_dir():
        raise SceneError(f"mesh file {mesh_path}{where} is a folder, not a mesh file")
    if not mesh_path.is_file():
        raise SceneError(f"mesh file {mesh_path}{where} does not exist")
    try:
        # unprocessed first: trimesh's processing drops faces with NaN vertices silently
        loaded = cast(trimesh.Scene, trimesh.load(mesh_path, force="scene", process=False))
        for key, geometry in loaded.geometry.items():
            if isinstance(geometry, trimesh.Trimesh):
                vertices = np.asarray(geometry.vertices, dtype=np.float64)
                if not np.isfinite(vertices).all():
                    bad = int((~np.isfinite(vertices).all(axis=1)).sum())
                    raise SceneError(
                        f"mesh file {mesh_path}: part {str(key)!r} has {bad} of "
                        f"{len(vertices)} vertices that are not finite (NaN or inf); "
                        "repair the mesh"
                    )
                geometry.process()  # what trimesh.load does by default (same arrays)
    except SceneError:
        raise
    except ImportError:
        # trimesh guesses a text encoding with an optional module when the bytes are
        # neither its binary format nor plain text: the file is not a mesh of its kind
        kind = mesh_path.suffix.lstrip(".").upper() or "mesh"
        raise SceneError(
            f"mesh file {mesh_path} does not parse: neither a binary nor a text {kind} file"
        ) from None
    except Exception as exc:  # trimesh raises many types for a corrupt file
        raise SceneError(
            one_line(f"mesh file {mesh_path} does not parse ({type(exc).__name__}: {exc})", 400)
        ) from None
    parts = []
    for node in loaded.graph.nodes_geometry:
        matrix, geometry = loaded.graph[node]
        mesh = loaded.geometry.get(geometry)
        if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces):
            parts.append((str(node), str(geometry), mesh, matrix))
    if not parts:
        raise SceneError(f"mesh file {mesh_path} holds no triangles")
    stem = mesh_path.stem if len(parts) == 1 else None
    objects: list[SceneObject[trimesh.Trimesh]] = []
    used: set[str] = set()
    for node, geometry, mesh, matrix in parts:
        names = _part_names(node, geometry, mesh, stem)
        material = next((materials[n] for n in names if n in materials), None)
        material = material or next((n for n in names if n in MATERIALS), None) or default
        if material is None:
            hint = (
                f"map it in [materials] of {mapping_file}"
                if mapping_file
                else (f"write {mesh_path.with_suffix('.toml')} with [materials] or default")
            )
            raise SceneError(
                one_line(
                    f"mesh file {mesh_path}: part {names[0]!r} "
                    f"(names {', '.join(map(repr, names))}) "
                    f"has no material: {hint}",
                    400,
                )
            )
        out = trimesh.Trimesh(
            vertices=np.asarray(mesh.vertices, dtype=np.float64),
            faces=np.asarray(mesh.faces),
            process=False,
        )
        out.apply_transform(transform.matrix @ matrix)
        out.update_faces(out.nondegenerate_faces())
        out.remove_unreferenced_vertices()
        if not len(out.faces):
            continue
        name = node if node not in used else f"{node}_{len(objects)}"
        used.add(name)
        objects.append(SceneObject(name, out, brdf_of(material), material))
    if not objects:
        raise SceneError(f"mesh file {mesh_path} holds no triangles of non-zero area")
    return objects
