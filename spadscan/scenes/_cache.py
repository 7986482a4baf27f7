"""The built-in scenes' meshes kept on disk, so a warm ``spadscan scan`` imports no trimesh.

Building ``street`` or ``lab`` needs trimesh (boxes, cylinders, an icosphere,
submeshes), and importing trimesh imports scipy's sparse, spatial, optimize and
ndimage: ~0.3 CPU-s of the ~1.5 s a warm scan spends before its workers start
(issue 15). The scenes are fixed numbers, so every build gives the same arrays.
The first build saves, per object, its name, its material(s) and the arrays a
:class:`raycast.scene.Scene` reads of its mesh (vertices, faces and trimesh's own
face normals); later loads read them back as :class:`MeshArrays`, so what is
traced is bit for bit what the build gives. The BRDFs are not stored: each
comes from its material (:func:`spadscan.scenes._common.brdf_of`), and a scene
whose BRDFs do not is not cached.

A cached scene's meshes are :class:`MeshArrays`, also right after a build (the
same objects either way): they have ``vertices``, ``faces``, ``face_normals``
and ``triangles``, none of trimesh's other methods.

The file's name holds a SHA-256 over the scene's source modules (``street.py``
or ``lab.py``, ``_common.py``, this file), numpy's version and the installed
trimesh (its ``__init__.py``'s path, size and modification time: finding them
imports nothing). It lives in ``NUMBA_CACHE_DIR`` when that is set (where the
user keeps what is compiled; an empty one is a first run for both) or else in
``spadscan/scenes/__pycache__``. It is written under a temporary name and
renamed (two runs that build at once each rename a whole file: the last one
stays); a folder that cannot be written means no cache, a file that cannot be
read is built again.

Writing a scene's file also deletes that scene's other entries (its older keys,
~1.6 MB each for ``street``, and temporaries a killed run left), only those whose
names are of that scene's pattern (:func:`_stale_entries`) and that nobody wrote
or read in the last hour: a read refreshes its file's modification time, so two
installs sharing one ``NUMBA_CACHE_DIR`` (another checkout, another numpy) do not
delete each other's entry while both are in use, nor one a concurrent run just
wrote. A process still reading a deleted file reads it whole (POSIX unlink); one
that finds it gone builds the scene.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import re
import secrets
import stat
import time
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from raycast.brdf import Brdf
from raycast.scene import SceneObject
from spadscan.scenes._common import brdf_of

__all__ = ["MeshArrays", "cached_objects", "cache_path"]

_HERE = Path(__file__).resolve().parent

# an entry written or read this recently is another run's (another key's) in use: kept
STALE_AFTER_S = 3600.0


@dataclass(frozen=True, eq=False)
class MeshArrays:
    """What a :class:`raycast.scene.Scene` reads of a ``trimesh.Trimesh``: a
    :class:`raycast.scene.TriangleMesh`.

    Attributes
    ----------
    vertices : (n, 3) float64 array [m]
    faces : (m, 3) int64 array
        Vertex indices of each triangle.
    face_normals : (m, 3) float64 array
        Unit normal of each face, as trimesh computed it.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_normals: np.ndarray

    @cached_property
    def triangles(self) -> np.ndarray:
        """(m, 3, 3) float64: the corners of each face (``trimesh.Trimesh.triangles``)."""
        return self.vertices[self.faces]


def _trimesh_stamp() -> str:
    spec = importlib.util.find_spec("trimesh")
    origin = spec.origin if spec is not None else None
    if origin is None:
        return "no trimesh"
    st = os.stat(origin)
    return f"{origin}:{st.st_size}:{st.st_mtime_ns}"


def cache_path(name: str) -> Path:
    """Where the built-in scene ``name``'s cache file is (it may not exist)."""
    h = hashlib.sha256()
    for module in (f"{name}.py", "_common.py", "_cache.py"):
        h.update((_HERE / module).read_bytes())
    h.update(f"numpy {np.__version__}; trimesh {_trimesh_stamp()}".encode())
    folder = os.environ.get("NUMBA_CACHE_DIR") or str(_HERE / "__pycache__")
    return Path(folder) / f"scene_{name}.{h.hexdigest()[:20]}.npz"


def _read(path: Path) -> list[SceneObject[MeshArrays]] | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            objects = []
            for i, (name, material) in enumerate(meta):
                mesh = MeshArrays(data[f"v{i}"], data[f"f{i}"], data[f"n{i}"])
                brdf: Brdf | tuple[Brdf, ...]
                if isinstance(material, str):
                    brdf = brdf_of(material)
                else:
                    material = tuple(material)
                    brdf = tuple(brdf_of(m) for m in material)
                objects.append(SceneObject(name, mesh, brdf, material))
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile):
        return None
    try:  # in use: not stale to another key's writer (a read-only folder: nobody writes)
        os.utime(path)
    except OSError:
        pass
    return objects


def _cacheable(objects: Sequence[SceneObject]) -> bool:
    """Every object's BRDF is its material's (so the file need not hold BRDFs)."""
    for o in objects:
        if isinstance(o.material, str):
            if not o.material or o.brdf != brdf_of(o.material):
                return False
        elif not isinstance(o.brdf, tuple) or o.brdf != tuple(brdf_of(m) for m in o.material):
            return False
    return True


def _write(path: Path, objects: Sequence[SceneObject]) -> None:
    arrays: dict[str, np.ndarray] = {}
    meta = []
    for i, o in enumerate(objects):
        arrays[f"v{i}"] = o.mesh.vertices
        arrays[f"f{i}"] = o.mesh.faces
        arrays[f"n{i}"] = o.mesh.face_normals
        meta.append([o.name, o.material if isinstance(o.material, str) else list(o.material)])
    arrays["meta"] = np.array(json.dumps(meta))
    # a unique sibling, made with the umask's permissions (as numba's cache files are)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(tmp, "xb") as f:
                np.savez(f, allow_pickle=False, **arrays)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError:  # a read-only install: no cache, every run builds
        return
    for stale in _stale_entries(path):
        try:
            stale.unlink()
        except OSError:  # gone already (another writer's sweep), or open on Windows
            pass


def _stale_entries(path: Path, now: float | None = None) -> Iterator[Path]:
    """The files beside cache file ``path`` that are its scene's other entries, untouched
    for :data:`STALE_AFTER_S`: ``scene_<name>.<20 hex>.npz`` of another key, or a
    temporary ``.scene_<name>.<20 hex>.npz.<pid>.<8 hex>``. Nothing else (no other
    scene's, no folder or link, not ``path``).
    """
    name = re.escape(path.name.split(".", 1)[0])  # scene_<name>
    pattern = re.compile(
        rf"{name}\.[0-9a-f]{{20}}\.npz|\.{name}\.[0-9a-f]{{20}}\.npz\.\d+\.[0-9a-f]{{8}}"
    )
    limit = (time.time() if now is None else now) - STALE_AFTER_S
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return
    for entry in entries:
        if entry.name == path.name or not pattern.fullmatch(entry.name):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if stat.S_ISREG(st.st_mode) and st.st_mtime < limit:
            yield Path(entry.path)


def _as_arrays(o: SceneObject) -> SceneObject[MeshArrays]:
    mesh = MeshArrays(
        np.array(o.mesh.vertices, dtype=np.float64),
        np.array(o.mesh.faces, dtype=np.int64),
        np.array(o.mesh.face_normals, dtype=np.float64),
    )
    return SceneObject(o.name, mesh, o.brdf, o.material)


def cached_objects(name: str, build: Callable[[], Sequence[SceneObject]]) -> Sequence[SceneObject]:
    """The objects of built-in scene ``name``: from the cache, else ``build()`` (then saved).

    ``build`` runs with Ctrl-C held back while it imports trimesh
    (:func:`spadscan.held.held_import`).
    """
    path = cache_path(name)
    objects = _read(path) if path.is_file() else None
    if objects is not None:
        return objects
    from spadscan.held import held_import

    held_import("trimesh")
    built = list(build())
    if not _cacheable(built):
        return built
    objects = [_as_arrays(o) for o in built]
    _write(path, objects)
    return objects
