r"""Each SPAD's background coupling from the exact coverage of its image by the visible faces.

The background coupling of SPAD :math:`i` is
:math:`\int_i W_0 T\,\rho_d/\pi` over the receiver rays that land on it
(:mod:`raycast.estimator`). Lambertian radiance is constant over a face of one
material, so the integral is a sum over the faces seen in the SPAD's image,
each its factor times its share of the image: what is needed is the *area* of
each face's visible part, not samples of it (analytic antialiasing:
E. Catmull, "A hidden-surface algorithm with anti-aliasing", SIGGRAPH 1978).
Here

.. math::

    C_i = G_i \, \frac{1}{A_i} \sum_k a_{ik} f_k ,

with :math:`G_i` the SPAD's share of the receiver's etendue (the camera
equation: vignetting, :math:`\cos^4`, the image Jacobian;
:attr:`~raycast.estimator.BackgroundQuadrature.geometry`), :math:`A_i` its
image's area in the tangent plane of the pupil's centre and :math:`a_{ik}` the
visible area of face :math:`k` in it (:func:`raycast._coverage_kernels.visible_areas`:
the faces projected from the pupil's centre, a central projection that keeps
edges straight, cut by polygon clipping). :math:`f_k = \rho_{d,k}/\pi`, plus for a perfect
mirror its reflectance times what it reflects, solved the same way over its
pieces (the scene mirrored in its plane). Rays only find which faces are
there: a grid of ``grid`` x ``grid`` per pitch over the array and a margin of
one pitch, each SPAD taking the first faces of the rays in its 3 x 3 pitches
and every face whose image meets it and comes nearer than those rays' farthest
hit (:func:`raycast._coverage_kernels.column_faces`); a reflection takes the
second faces of the rays through its mirror and the faces that share an edge
with them. Where these leave part of an image uncovered, a ray is traced into
each such piece (``passes`` times), and what is still uncovered is sky (a ray
near it escaped) or takes the covered part's mean.

Two approximations, both measured on the street (docs/scan.md, "Exact
coverage"): the faces are seen from the pupil's centre (the 4.9 mm pupil's
parallax: at the same directions, 0.01-0.43 % rms per SPAD against every pupil
point, 1 of 2274 SPADs beyond 5 %), and :math:`G_i / A_i` is constant over the
SPAD's image (the sensor's landing is sharp: every ray of a pitch cell lands on
its SPAD). A face that no ray meets, that is not in the index, and that leaves
no gap is missed (in a reflection, a thin object between the rays); a mirror
seen in a mirror takes the mean of its rays; of two coplanar faces that
overlap, the later one is seen.
"""

from __future__ import annotations

import weakref

import numpy as np

from raycast import _coverage_kernels as _ck
from raycast.estimator import Beam, _PupilSampling, _radiance_walk, background_quadrature
from raycast.geometry import Pose
from raycast.instrument import Instrument
from raycast.scene import Scene

__all__ = ["coverage_background", "prepare_coverage", "scene_faces", "CoverageStats"]

# the faces in front of this plane of the pupil's centre are projected [m]
_Z_NEAR_M = 1e-3
# uncovered pieces above this fraction of a SPAD's image get a ray of their own
_GAP_FRACTION = 1e-4
# a SPAD the polygon cutting gives up on takes a grid of this many rays a side
_FALLBACK_GRID = 8
# the quadrature whose per-SPAD geometry G_i is used (exact to 3e-6 at 2 levels)
_GEOMETRY_LEVELS = 2

_FACES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def scene_faces(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The scene's triangles (n_faces, 3, 3) [m] and each face's edge neighbours (n_faces, 3).

    Neighbour ``s`` of a face shares its edge from vertex ``s`` to ``s + 1`` (vertices
    matched by position to 1e-9 m, so across objects too); -1 where no other face
    has that edge. In the scene's global face order, cached per scene.

    Examples
    --------
    >>> import trimesh
    >>> from raycast.brdf import lambertian
    >>> from raycast.scene import Scene, SceneObject
    >>> box = SceneObject("b", trimesh.creation.box(), lambertian(0.5))
    >>> tri, adj = scene_faces(Scene((box,)))
    >>> tri.shape, bool((adj >= 0).all())  # a closed box: every edge has two faces
    ((12, 3, 3), True)
    """
    cached = _FACES.get(scene)
    if cached is not None:
        return cached
    tri = np.ascontiguousarray(
        np.concatenate([np.asarray(o.mesh.triangles, np.float64) for o in scene.objects])
    )
    n = len(tri)
    _, vid = np.unique(np.round(tri.reshape(-1, 3) * 1e9), axis=0, return_inverse=True)
    vid = vid.reshape(n, 3)
    a, b = vid, np.roll(vid, -1, axis=1)  # edge s: vertex s -> s + 1
    edge = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=-1).reshape(-1, 2)
    _, eid = np.unique(edge, axis=0, return_inverse=True)
    order = np.argsort(eid, kind="stable")
    sorted_id = eid[order]
    start = np.flatnonzero(np.r_[True, sorted_id[1:] != sorted_id[:-1]])
    stop = np.r_[start[1:], len(order)]
    pair = start[(stop - start) >= 2]  # an edge's first two faces name each other
    adj = np.full(3 * n, -1, np.int64)
    x, y = order[pair], order[pair + 1]
    adj[x], adj[y] = y // 3, x // 3
    out = (tri, adj.reshape(n, 3))
    for arr in out:
        arr.flags.writeable = False
    _FACES[scene] = out
    return out


def _trace(
    scene: Scene,
    o: np.ndarray,
    d: np.ndarray,
    pose: Pose | None,
    max_bounces: int,
    axis: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """First and second face (-1: none; second -2: no mirror at the first), radiance
    factor and the first hit's distance along ``axis`` (scene frame; inf: none) of rays
    (o, d) in the instrument frame.

    The factor is :func:`raycast.estimator._radiance_factor`'s: the same walk
    (:func:`raycast.estimator._radiance_walk`), which shows this the faces it meets.
    """
    n = len(o)
    first = np.full(n, -1, np.int64)
    second = np.full(n, -2, np.int64)
    z = np.full(n, np.inf)
    face_base = scene.packed_faces[0]

    def record(
        bounce: int,
        ray: np.ndarray,
        geom: np.ndarray,
        prim: np.ndarray,
        t: np.ndarray,
        d: np.ndarray,
    ) -> None:
        hit = geom >= 0
        if bounce == 0:  # every ray still traced: ray == arange(n)
            first[hit] = face_base[geom[hit]] + prim[hit]
            z[hit] = t[hit] * (d[hit] @ axis)
        elif bounce == 1:
            second[ray] = np.where(hit, face_base[np.maximum(geom, 0)] + prim, -1)

    out = _radiance_walk(scene, o, d, pose, max_bounces, record)
    return first, second, out, z


def prepare_coverage(scene: Scene, instrument: Instrument) -> None:
    """Make (and cache) what :func:`coverage_background` takes from the instrument and
    the scene alone: the per-SPAD geometry's quadrature and the scene's faces."""
    background_quadrature(instrument, _GEOMETRY_LEVELS)
    scene_faces(scene)


class CoverageStats(dict):
    """Counts of :func:`coverage_background`'s SPADs by how they were found, and its rays."""


def coverage_background(
    scene: Scene,
    instrument: Instrument,
    *,
    pose: Pose | None = None,
    max_bounces: int = 4,
    illumination: Beam | None = None,
    grid: int = 2,
    passes: int = 2,
    stats: CoverageStats | None = None,
) -> np.ndarray:
    r"""Each SPAD's background coupling [m^2] from the visible faces' areas in its image.

    The module docstring gives the estimator. ``grid`` rays per pitch across
    find the faces, ``passes`` rounds of rays into the uncovered pieces fill the
    gaps. ``pose`` places the instrument; ``illumination`` is not used (the
    background does not depend on the laser), kept for the callers' symmetry.
    ``stats``, if given, receives the SPADs per status (``uniform``: one factor
    around it; ``exact``: covered by the candidates; ``sky``: the rest is sky;
    ``failed``: a grid of rays instead) and the rays traced.
    """
    del illumination
    if pose is not None and pose.is_identity:
        pose = None
    layout = instrument.layout
    n_rows, n_cols, pitch = layout.n_rows, layout.n_cols, layout.pitch_m
    s = _PupilSampling.of(instrument)
    geometry = background_quadrature(instrument, _GEOMETRY_LEVELS).geometry
    tri, adj = scene_faces(scene)
    normal, parts = scene.packed_faces[1], scene.packed_faces[3]
    # the pupil's centre and the tangent plane's axes in the scene frame
    c, b, e1, e2 = s.centre, s.axis, s.e1, s.e2
    if pose is not None:
        c = pose.points(c[None])[0]
        b, e1, e2 = pose.directions(np.stack([s.axis, s.e1, s.e2]))
    inv, uv0 = s.inv_jacobian, s.uv0
    jac = np.linalg.inv(inv)

    def to_t(uv: np.ndarray) -> np.ndarray:
        return (uv - uv0) @ inv.T

    def trace(uv: np.ndarray) -> tuple[np.ndarray, ...]:
        t = to_t(uv)
        d = s.axis + t[..., :1] * s.e1 + t[..., 1:] * s.e2
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return _trace(scene, np.broadcast_to(s.centre, d.shape), d, pose, max_bounces, b)

    # the grid rays over the array and a margin of one pitch
    nx, ny = (n_cols + 2) * grid, (n_rows + 2) * grid
    x = (np.arange(nx) + 0.5) * (pitch / grid) - (0.5 * n_cols + 1) * pitch
    y = (np.arange(ny) + 0.5) * (pitch / grid) - (0.5 * n_rows + 1) * pitch
    face, face2, factor, hit_z = (
        a.reshape(nx, ny)
        for a in trace(np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1).reshape(-1, 2))
    )
    # the faces that meet each row of SPADs
    edge = np.array([[x[0], y[0]], [x[-1], y[0]], [x[0], y[-1]], [x[-1], y[-1]]])
    t_edge = to_t(edge)
    t_box = np.array([*np.sort(t_edge[:, 0])[[0, -1]], *np.sort(t_edge[:, 1])[[0, -1]]])
    t_box += np.array([-1.0, 1.0, -1.0, 1.0]) * (pitch / grid) * np.abs(inv).max()
    rows = _ck.column_faces(tri, c, b, e1, e2, _Z_NEAR_M, jac, uv0, pitch, n_rows, n_cols, t_box)
    # each SPAD's image: a parallelogram in t, counter-clockwise
    n_spad = layout.n_spad
    col, row = np.arange(n_spad) % n_cols, np.arange(n_spad) // n_cols
    x0 = (col - 0.5 * n_cols) * pitch
    y0 = (row - 0.5 * n_rows) * pitch
    square = ((0, 0), (1, 0), (1, 1), (0, 1))
    corners = to_t(np.stack([np.stack([x0 + u * pitch, y0 + v * pitch], -1) for u, v in square], 1))
    if np.linalg.det(inv) < 0.0:
        corners = corners[:, ::-1]
    corners = np.ascontiguousarray(corners)
    mean = np.zeros(n_spad)
    status = np.zeros(n_spad, np.int64)
    gaps = np.zeros((n_spad, _ck._MAXU, 3))
    todo = np.ones(n_spad, bool)
    extra: list[tuple[np.ndarray, ...]] = []
    n_gap_rays = 0
    for p in range(passes + 1):
        if extra:
            es, ef, ef2, ev, ez = (np.concatenate(x) for x in zip(*extra, strict=True))
            order = np.argsort(es, kind="stable")
            ptr = np.searchsorted(es[order], np.arange(n_spad + 1))
            ef, ef2, ev, ez = ef[order], ef2[order], ev[order], ez[order]
        else:
            ptr = np.zeros(n_spad + 1, np.int64)
            ef, ef2 = np.zeros(0, np.int64), np.zeros(0, np.int64)
            ev, ez = np.zeros(0), np.zeros(0)
        _ck.coverage_column(
            n_rows, n_cols, grid, face, face2, factor, hit_z, ptr, ef, ef2, ev, ez, todo,
            p == passes, tri,
            normal, parts, adj, *rows, pitch, c, b, e1, e2, corners, _Z_NEAR_M, _GAP_FRACTION, mean,
            status, gaps,
        )  # fmt: skip
        todo = status == _ck.GAPS
        if not todo.any():
            break
        spad_g, slot = np.nonzero((gaps[:, :, 0] > 0.0) & todo[:, None])
        t_gap = gaps[spad_g, slot, 1:]
        uv_gap = t_gap @ jac.T + uv0
        n_gap_rays += len(uv_gap)
        extra.append((spad_g, *trace(uv_gap)))
    failed = np.flatnonzero(status == _ck.FAILED)
    if failed.size:
        k = _FALLBACK_GRID
        sub = (np.arange(k) + 0.5) / k
        fx = x0[failed, None, None] + pitch * sub[None, :, None]
        fy = y0[failed, None, None] + pitch * sub[None, None, :]
        fuv = np.stack(np.broadcast_arrays(fx, fy), axis=-1).reshape(-1, 2)
        mean[failed] = trace(fuv)[2].reshape(len(failed), -1).mean(axis=1)
    if stats is not None:
        stats.update(
            uniform=int(np.sum(status == _ck.UNIFORM)),
            exact=int(np.sum(status == _ck.EXACT)),
            sky=int(np.sum(status == _ck.SKY)),
            failed=int(failed.size),
            grid_rays=int(nx * ny),
            gap_rays=n_gap_rays,
            fallback_rays=int(failed.size * _FALLBACK_GRID**2),
        )
    return geometry * mean
