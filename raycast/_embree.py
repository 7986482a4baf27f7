"""The one adapter to embreex: float32 scenes with a local origin, threaded queries.

Embree works in float32. Vertices are shifted to a local origin (the centre of
their bounding box) before the conversion, and ray origins are shifted the
same way, so precision follows the scene's size, not its distance from the
world origin. Callers recompute hit points in float64 from the returned face.

embreex releases the GIL inside ``scene.run``; a large batch is split into
contiguous chunks that threads trace concurrently. Each ray's answer does not
depend on the split, so results are identical for any thread count.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import cache
from typing import Any

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

__all__ = ["EmbreeScene", "default_threads", "serial_queries", "executor"]

# Below this many rays per thread the thread hand-off costs more than it saves.
_MIN_RAYS_PER_THREAD = 16_384


def default_threads() -> int:
    """Threads to use when the caller asks for 0 (one per available core)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


@cache
def executor(n_threads: int) -> ThreadPoolExecutor:
    """A shared pool of ``n_threads`` worker threads."""
    return ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="embree")


_local = threading.local()


class RayTally:
    """Rays handed to Embree by one computation, whatever thread ran its queries.

    Installed with :func:`counting_rays`; a worker thread joins the tally of
    the computation it works for with :meth:`joined`. Scenes shared by
    computations running at the same time (the columns of a scan) thus count
    each computation's own rays, unlike ``EmbreeScene.rays_traced``.
    """

    def __init__(self) -> None:
        self.n = 0
        self._lock = threading.Lock()

    def add(self, n: int) -> None:
        with self._lock:
            self.n += n

    @contextmanager
    def joined(self) -> Iterator[RayTally]:
        previous = getattr(_local, "tally", None)
        _local.tally = self
        try:
            yield self
        finally:
            _local.tally = previous


def counting_rays() -> Any:
    """``with counting_rays() as tally:`` counts this thread's Embree rays in ``tally.n``."""
    return RayTally().joined()


def current_tally() -> RayTally | None:
    """The tally this thread counts into, if any."""
    return getattr(_local, "tally", None)


@contextmanager
def serial_queries() -> Iterator[None]:
    """Within this block, this thread's queries run on this thread only.

    Used by callers that already split their work across threads (one chunk of
    rays per worker), so that queries do not fan out a second time.
    """
    previous = getattr(_local, "serial", False)
    _local.serial = True
    try:
        yield
    finally:
        _local.serial = previous


class EmbreeScene:
    """A committed Embree scene of triangle meshes.

    Parameters
    ----------
    meshes : sequence of ((nv, 3) float, (nf, 3) int)
        Vertices [m] and faces of each mesh; the mesh index is Embree's geomID.
    threads : int
        Threads per query (0 = one per core).
    """

    def __init__(self, meshes: Sequence[tuple[np.ndarray, np.ndarray]], threads: int = 0) -> None:
        all_v = np.concatenate([np.asarray(v, dtype=np.float64) for v, _ in meshes])
        self.origin_m = 0.5 * (all_v.min(axis=0) + all_v.max(axis=0))
        # the largest local coordinate of a vertex [m] (what float32 rounds, relative)
        self.half_extent_m = 0.5 * float(np.max(all_v.max(axis=0) - all_v.min(axis=0)))
        self.threads = threads or default_threads()
        self.rays_traced = 0  # every ray handed to Embree by this scene
        self._count_lock = threading.Lock()
        self._scene = rtcore_scene.EmbreeScene()
        self._meshes = []  # keep the geometry objects alive with the scene
        for vertices, faces in meshes:
            local = (np.asarray(vertices, dtype=np.float64) - self.origin_m).astype(np.float32)
            self._meshes.append(
                TriangleMesh(self._scene, local, np.ascontiguousarray(faces, dtype=np.int32))
            )

    def _run(
        self, origins: np.ndarray, directions: np.ndarray, *, local: bool = False, **kwargs: Any
    ) -> list:
        if local:  # already float32 in the scene's local frame
            o, d = origins, directions
        else:
            o = np.ascontiguousarray(origins - self.origin_m, dtype=np.float32)
            d = np.ascontiguousarray(directions, dtype=np.float32)
        dists = kwargs.pop("dists", None)
        n = len(o)
        with self._count_lock:
            self.rays_traced += n
        tally = current_tally()
        if tally is not None:
            tally.add(n)
        n_chunks = min(self.threads, max(1, n // _MIN_RAYS_PER_THREAD))
        if n_chunks == 1 or getattr(_local, "serial", False):
            extra = {} if dists is None else {"dists": np.ascontiguousarray(dists, np.float32)}
            return [self._scene.run(o, d, **extra, **kwargs)]
        bounds = np.linspace(0, n, n_chunks + 1).astype(np.int64)

        def one(i: int) -> Any:
            s = slice(bounds[i], bounds[i + 1])
            extra = {} if dists is None else {"dists": np.ascontiguousarray(dists[s], np.float32)}
            return self._scene.run(o[s], d[s], **extra, **kwargs)

        return list(executor(n_chunks).map(one, range(n_chunks)))

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit of each ray.

        Parameters
        ----------
        origins, directions : (n, 3) float
            Ray origins [m] (world frame) and unit directions.

        Returns
        -------
        geom_id : (n,) int32
            Mesh index hit, -1 for a miss.
        prim_id : (n,) int32
            Face index within that mesh.
        t : (n,) float64
            Embree's (float32) hit distance [m]; ``inf`` for a miss.
        """
        if len(origins) == 0:
            empty = np.zeros(0, np.int32)
            return empty, empty, np.zeros(0)
        parts = self._run(origins, directions, output=1)
        geom = np.concatenate([p["geomID"] for p in parts])
        prim = np.concatenate([p["primID"] for p in parts])
        t = np.concatenate([p["tfar"] for p in parts]).astype(np.float64)
        t[geom < 0] = np.inf
        return geom, prim, t

    def intersect_local(
        self, o32: np.ndarray, d32: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`intersect` for float32 origins already shifted by ``origin_m``.

        Returns geomID, primID and Embree's float32 distance (undefined on a miss:
        test ``geom_id < 0``).
        """
        if len(o32) == 0:
            empty = np.zeros(0, np.int32)
            return empty, empty, np.zeros(0, np.float32)
        parts = self._run(o32, d32, output=1, local=True)
        if len(parts) == 1:  # no copies for a batch traced on one thread
            geom, prim, t = parts[0]["geomID"], parts[0]["primID"], parts[0]["tfar"]
        else:
            geom = np.concatenate([p["geomID"] for p in parts])
            prim = np.concatenate([p["primID"] for p in parts])
            t = np.concatenate([p["tfar"] for p in parts])
        return geom, prim, t

    def occluded_local(
        self, o32: np.ndarray, d32: np.ndarray, max_dist32: np.ndarray
    ) -> np.ndarray:
        """:meth:`occluded` for float32 rays already shifted by ``origin_m``."""
        if len(o32) == 0:
            return np.zeros(0, bool)
        parts = self._run(o32, d32, dists=max_dist32, query="OCCLUDED", local=True)
        return (parts[0] if len(parts) == 1 else np.concatenate(parts)) >= 0

    def occluded(
        self, origins: np.ndarray, directions: np.ndarray, max_dist_m: np.ndarray
    ) -> np.ndarray:
        """(n,) bool: True where something lies on the ray before ``max_dist_m``."""
        if len(origins) == 0:
            return np.zeros(0, bool)
        parts = self._run(origins, directions, dists=np.asarray(max_dist_m), query="OCCLUDED")
        return np.concatenate(parts) >= 0
