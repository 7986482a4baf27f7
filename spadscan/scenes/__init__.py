"""The scenes catalogue: built-in scenes, mesh files and Virtual KITTI frames as ``raycast`` scenes.

Frame convention (every scene, fixed): metres, origin at the instrument's exit
pupil, OpenCV camera axes: +x right, +y down, +z forward (the centre of the
scan). Vertical is y. Materials are rows of ``optics.materials``; each
object's BRDF comes from :func:`brdf_of`. Details in ``docs/scenes.md``.

>>> bundle = load_scene("lab")
>>> bundle.object_names[0], bundle.source
('white_target_1.5m', 'built-in')
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from raycast.scene import SceneObject
from spadbase.errors import SceneError
from spadscan.scenes._common import SceneBundle, brdf_of, bundle

__all__ = ["SceneBundle", "SCENES", "brdf_of", "load_scene", "load_vkitti"]

SCENES: tuple[str, ...] = ("street", "lab")


def _build_street() -> Sequence[SceneObject]:
    from spadscan.scenes.street import build_street

    return build_street()


def _build_lab() -> Sequence[SceneObject]:
    from spadscan.scenes.lab import build_lab

    return build_lab()


# each built-in scene's builder: run only when its cache has nothing (spadscan.scenes._cache)
_BUILDERS = {"street": _build_street, "lab": _build_lab}


def _held_trimesh() -> None:
    """Import trimesh with Ctrl-C held back (``spadscan.held``), before a scene file's
    modules import it: a scan no longer imports it at start-up (``spadscan.cli``)."""
    from spadscan.held import held_import

    held_import("trimesh")


def _threads(threads: int) -> int:
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
        raise SceneError(f"threads = {threads!r} must be an integer >= 0 (0 = one per core)")
    return threads


def load_vkitti(
    path: str | os.PathLike,
    *,
    frame: int | None = None,
    camera: int = 0,
    stride: int = 2,
    threads: int = 1,
) -> SceneBundle:
    """A Virtual KITTI frame (folder or depth PNG) as a scene, with a frame and stride.

    Layouts, the mesh rule and the class -> material table are in
    :mod:`spadscan.scenes.vkitti` and ``docs/scenes.md``.
    """
    _held_trimesh()
    from spadscan.scenes.vkitti import load_vkitti_objects

    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise SceneError(f"stride = {stride!r} must be an integer >= 1")
    objects, files = load_vkitti_objects(Path(path), frame=frame, camera=camera, stride=stride)
    p = Path(path).resolve()
    return bundle(p.stem if p.is_file() else p.name, objects, str(p), _threads(threads))


def _from_toml(path: Path, threads: int) -> SceneBundle:
    from spadscan.scenes.files import load_mesh_objects, read_scene_toml
    from spadscan.scenes.vkitti import load_vkitti_objects

    spec = read_scene_toml(path)
    if "mesh" in spec.data:
        objects = load_mesh_objects(
            spec.file("mesh"),
            materials=spec.materials,
            default=spec.default,
            transform=spec.transform,
            mapping_file=path,
        )
    else:
        d = spec.data
        if not spec.file("vkitti").exists():
            raise SceneError(
                f"scene file {path}: vkitti = {d['vkitti']!r} "
                f"({spec.file('vkitti')}) does not exist"
            )
        objects, _ = load_vkitti_objects(
            spec.file("vkitti"),
            frame=d.get("frame"),
            camera=d.get("camera", 0),
            stride=d.get("stride", 2),
            min_plane_distance_m=d.get("min_plane_distance_m", 0.5),
            edge_depth_ratio=d.get("edge_depth_ratio", 0.05),
            materials=spec.materials,
            default=spec.default,
            transform=spec.transform.matrix,
            mapping_file=path,
        )
    return bundle(path.stem, objects, str(path), threads)


def _from_mesh(path: Path, threads: int) -> SceneBundle:
    from spadscan.scenes.files import Transform, load_mesh_objects

    sibling = path.with_suffix(".toml")
    if sibling.is_file():
        from spadscan.scenes.files import read_scene_toml

        spec = read_scene_toml(sibling)
        if "mesh" not in spec.data or spec.file("mesh") != path:
            raise SceneError(
                f"scene file {sibling} beside {path.name} must have mesh = {path.name!r}"
            )
        return _from_toml(sibling, threads)
    objects = load_mesh_objects(
        path, materials={}, default=None, transform=Transform(), mapping_file=None
    )
    return bundle(path.stem, objects, str(path), threads)


def load_scene(spec: str | os.PathLike, *, threads: int = 1) -> SceneBundle:
    """Load a scene by name or path; what ``spec`` is decides how.

    Parameters
    ----------
    spec : str or os.PathLike
        * ``"street"`` or ``"lab"`` (a plain string equal to a name of :data:`SCENES`;
          built-in names win over a file of that name: write ``./street`` for the file);
        * a ``.toml`` scene file: ``mesh = FILE`` with a ``[materials]`` mapping, or
          ``vkitti = FOLDER`` with ``frame``, ``stride``... (:mod:`spadscan.scenes.files`);
        * a mesh file trimesh loads (``.glb .gltf .obj .ply .stl .off``): with a sibling
          ``<stem>.toml`` (whose ``mesh`` must name it) for the mapping; without one, every
          part's node, mesh or material name must be a key of ``optics.materials``;
        * a folder, or a ``.png`` depth file: a Virtual KITTI frame (version 1 or 2, layouts
          in :mod:`spadscan.scenes.vkitti`): the lowest frame number of a folder, vertex
          stride 2 (:func:`load_vkitti` or a scene TOML choose others).
    threads : int
        Threads per Embree query of the scene (0 = one per core).

    Returns
    -------
    SceneBundle

    Raises
    ------
    SceneError
        One line naming the file, key, part or material at fault.
    """
    threads = _threads(threads)
    if isinstance(spec, str) and spec in SCENES:
        from spadscan.scenes._cache import cached_objects

        return bundle(spec, cached_objects(spec, _BUILDERS[spec]), "built-in", threads)
    if not isinstance(spec, str | os.PathLike):
        raise SceneError(f"scene {spec!r} must be a name or a path")
    path = Path(spec).expanduser()
    if not path.exists():
        raise SceneError(
            f"scene {str(spec)!r} is neither a built-in scene "
            f"({', '.join(SCENES)}) nor an existing file or folder"
        )
    path = path.resolve()
    suffix = path.suffix.lower()
    _held_trimesh()
    from spadscan.scenes.files import MESH_SUFFIXES

    if path.is_dir() and suffix in MESH_SUFFIXES + (".toml",):
        raise SceneError(f"scene {path} is a folder, not a {suffix} file")
    if path.is_dir() or suffix == ".png":
        return load_vkitti(path, threads=threads)
    if suffix == ".toml":
        return _from_toml(path, threads)
    if suffix in MESH_SUFFIXES:
        return _from_mesh(path, threads)
    raise SceneError(
        f"scene file {path} has an unknown type {suffix or '(no suffix)'!r}: "
        f"use a .toml scene file, a mesh ({' '.join(MESH_SUFFIXES)}) or a "
        "Virtual KITTI folder"
    )
