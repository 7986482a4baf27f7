"""Each SPAD's background from the exact coverage of its image (``raycast.coverage``).

Against closed forms nobody here wrote: the camera equation of a thin lens on
a uniform Lambertian wall (per SPAD, ``scipy.integrate.dblquad`` of
``cos^4``); on a wall cut by a straight edge (a second material, or the sky)
each SPAD's covered share, integrated across the SPAD with
``scipy.integrate.quad``; a panel in front of the wall (occlusion: the share
of two rectangles); and against every ray of a dense quadrature
(``full_background``, every pupil point: the estimator's pinhole is the one
approximation left) within a few of that reference's own errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy import integrate

from raycast import _coverage_kernels as ck
from raycast.brdf import lambertian
from raycast.coverage import CoverageStats, coverage_background, scene_faces
from raycast.estimator import _PupilSampling, background_quadrature, full_background, trace_position
from raycast.scene import Scene, SceneObject

RHO_A, RHO_B = 0.6, 0.1
DISTANCE_M = 10.0


def test_uniform_wall_gives_every_spad_its_camera_equation(
    automotive, camera_equation, beam_wall
) -> None:
    """One Lambertian wall over the field: every SPAD sees one factor, so its coupling
    is its etendue share times rho / pi, the camera equation within the geometry
    quadrature's bound (~1e-3; cos^4 falls 3.3 % over the rows, which it resolves)."""
    config, instrument = automotive
    scene = beam_wall(instrument, RHO_A, threads=1)
    expected, bound = camera_equation(config, instrument, RHO_A, levels=2)
    assert expected.max() / expected.min() > 1.03
    stats = CoverageStats()
    got = coverage_background(scene, instrument, stats=stats)
    assert bound < 2e-3
    np.testing.assert_allclose(got, expected, rtol=bound)
    assert stats["uniform"] == instrument.layout.n_spad


def _frame(instrument):
    s = _PupilSampling.of(instrument)
    return s, np.linalg.inv(s.inv_jacobian)


def _quad(s, corners_xy: list[tuple[float, float]], distance: float) -> trimesh.Trimesh:
    """A planar polygon (fan-triangulated) at ``distance`` along the axis, corners in the
    plane's (e1, e2) coordinates [m]."""
    v = np.array([s.centre + distance * s.axis + x * s.e1 + y * s.e2 for x, y in corners_xy])
    faces = [[0, k, k + 1] for k in range(1, len(v) - 1)]
    return trimesh.Trimesh(v, np.array(faces), process=False)


def _edge_scene(instrument, sky: bool) -> tuple[Scene, float, float]:
    """A wall at 10 m cut by a straight edge x = x0 + k y (plane coordinates): material
    A on its left, B (or nothing: the sky) on its right. The edge crosses the 4 columns
    of SPADs along the 120 rows, so most rows have a SPAD it cuts."""
    s, _ = _frame(instrument)
    half = 2.0
    x0, k = 0.004, 0.03
    left = _quad(s, [(-half, -half), (x0 - k * half, -half), (x0 + k * half, half), (-half, half)],
                 DISTANCE_M)  # fmt: skip
    objects = [SceneObject("a", left, lambertian(RHO_A))]
    if not sky:
        right = _quad(
            s,
            [(x0 - k * half, -half), (half, -half), (half, half), (x0 + k * half, half)],
            DISTANCE_M,
        )
        objects.append(SceneObject("b", right, lambertian(RHO_B)))
    return Scene(tuple(objects), threads=1), x0, k


def _edge_line(instrument, k: float, x0_m):
    """The wall's edge X = x0 + k Y (at ``DISTANCE_M``) as the sensor line
    a ux + b uy + c = 0, via the lens's inverse image Jacobian (``c`` as ``x0_m``'s shape)."""
    s, _ = _frame(instrument)
    m = s.inv_jacobian
    a = DISTANCE_M * (m[0, 0] - k * m[1, 0])
    b = DISTANCE_M * (m[0, 1] - k * m[1, 1])
    return a, b, -a * s.uv0[0] - b * s.uv0[1] - x0_m


def _left_share(instrument, x0_m: float, k: float) -> np.ndarray:
    """Each SPAD's share of its image left of the edge. The image is the square
    [x, x + p] x [y, y + p] on the sensor, seen at t = M (uv - uv0) (M the lens's inverse
    image Jacobian), and a wall point (X, Y) at distance D at t = (X, Y) / D, so the
    edge X = x0 + k Y is the line g(uv) = a ux + b uy + c = 0 on the sensor; for each
    ux the left part of [y, y + p] is an interval, whose length ``quad`` integrates."""
    a, b, c = _edge_line(instrument, k, x0_m)
    lay = instrument.layout
    p = lay.pitch_m
    assert abs(b) > 0.0
    out = np.empty(lay.n_spad)
    for i, (r, col) in enumerate(lay.spad_rc):
        ux0, uy0 = (col - lay.n_cols / 2) * p, (r - lay.n_rows / 2) * p

        def length(ux: float, uy0: float = uy0) -> float:
            cross = -(a * ux + c) / b  # g < 0 below the crossing if b > 0, above if not
            below = min(max(cross - uy0, 0.0), p)
            return below if b > 0 else p - below

        val, _ = integrate.quad(length, ux0, ux0 + p, epsabs=1e-15 * p * p, epsrel=1e-13, limit=200)
        out[i] = val / (p * p)
    return out


def _left_share_closed(instrument, x0_m: np.ndarray, k: float) -> np.ndarray:
    """:func:`_left_share` for many edge offsets at once (n_offsets, n_spad): the
    interval length is ``clip(h(ux), 0, p)`` with h linear in ux, whose integral over
    [x, x + p] is elementary (split where h crosses 0 and p)."""
    a, b, c = _edge_line(instrument, k, np.asarray(x0_m, float)[:, None])
    lay = instrument.layout
    p = lay.pitch_m
    ux0 = (lay.spad_rc[:, 1] - lay.n_cols / 2) * p
    uy0 = (lay.spad_rc[:, 0] - lay.n_rows / 2) * p
    # h(ux) = slope ux + icpt: the length left of the edge in [uy0, uy0 + p] before clipping
    slope = np.broadcast_to(-a / b if b > 0 else a / b, c.shape)
    icpt = (-c / b - uy0) if b > 0 else (uy0 + p + c / b)

    def prim(x: np.ndarray) -> np.ndarray:
        """The integral of clip(h, 0, p) from h's start (0 or p) to x, h rising or falling."""
        grow = slope > 0
        z0, zp = -icpt / slope, (p - icpt) / slope
        start, stop = np.where(grow, z0, zp), np.where(grow, zp, z0)
        inside = np.clip(x, start, stop)
        part = 0.5 * slope * (inside**2 - start**2) + icpt * (inside - start)
        part = np.where(grow, part, p * (inside - start) - part)
        return part + p * np.clip(x - stop, 0.0, None) * grow

    x1 = ux0 + p
    if np.allclose(slope, 0.0):
        return np.clip(icpt, 0.0, p) / p
    grow = slope > 0
    total = prim(x1) - prim(ux0)
    # where h falls, it is p before its start and 0 after its stop
    start = np.where(grow, -icpt / slope, (p - icpt) / slope)
    fall_before = p * (np.clip(x1, None, start) - np.clip(ux0, None, start))
    total = np.where(grow, total, total + fall_before)
    return total / (p * p)


@pytest.mark.parametrize("sky", [False, True])
def test_a_straight_edge_gives_each_spad_its_covered_share(automotive, sky: bool) -> None:
    """Two materials (or a material and the sky) meeting along a straight edge: each
    SPAD's coupling is its etendue share times the area-weighted factor, the share left
    of the edge integrated independently (quad); to 1e-9 relative, the rounding of the
    polygon cutting and of the quadrature; where the sky is, the gap rays confirm it."""
    _config, instrument = automotive
    scene, x0, k = _edge_scene(instrument, sky)
    share = _left_share(instrument, x0, k)
    cut = (share > 1e-6) & (share < 1 - 1e-6)
    assert cut.sum() >= 100  # the edge crosses many SPADs, at many shares
    assert np.ptp(share[cut]) > 0.8
    geometry = background_quadrature(instrument, 2).geometry
    rho_b = 0.0 if sky else RHO_B
    expected = geometry * (RHO_A * share + rho_b * (1.0 - share)) / math.pi
    stats = CoverageStats()
    got = coverage_background(scene, instrument, stats=stats)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12 * expected.max())
    assert stats["failed"] == 0
    if sky:
        assert stats["sky"] > 0


def test_an_edge_against_every_pupil_point(automotive) -> None:
    """The same edge against ``full_background`` at 1024 rays per SPAD, every pupil
    point (the estimator sees from the pupil's centre): per SPAD within 5 of the
    reference's own errors (from four independent scrambles) plus the pinhole's bias:
    each pupil point sees the edge shifted (by up to 0.11 pitch at 10 m), linearly in
    the point, so the share is right where the edge crosses the SPAD from side to
    side but not where it cuts a corner; the share averaged over the pupil is
    integrated in closed form (the semicircle law of the shift), and the difference
    from the pinhole's share is the bias allowed (plus 1e-3 for the quadrature's
    cos^4 across a SPAD)."""
    config, instrument = automotive
    scene, x0, k = _edge_scene(instrument, sky=False)
    share = _left_share(instrument, x0, k)
    np.testing.assert_allclose(_left_share_closed(instrument, np.array([x0]), k)[0], share,
                               atol=1e-12)  # fmt: skip
    # from pupil point (a1, a2) the wall point seen in direction t is (a1, a2) + D t: the
    # edge's offset becomes x0 + k a2 - a1, and over the uniform pupil disc of radius R
    # the shift u = k a2 - a1 has the semicircle density of radius R sqrt(1 + k^2),
    # integrated by Gauss-Chebyshev (second kind) nodes
    radius = config.receiver.lens_diameter_m / 2 * math.sqrt(1 + k * k)
    n = 400
    node = np.cos(np.arange(1, n + 1) * math.pi / (n + 1))
    weight = np.sin(np.arange(1, n + 1) * math.pi / (n + 1)) ** 2
    weight /= weight.sum()
    averaged = weight @ _left_share_closed(instrument, x0 + radius * node, k)
    pinhole = geometry_share = None
    del pinhole, geometry_share
    bias = (RHO_A - RHO_B) * np.abs(averaged - share) / (RHO_A * share + RHO_B * (1 - share))
    runs = np.array([full_background(scene, instrument, levels=5, seed=s) for s in (7, 8, 9, 10)])
    ref = runs.mean(axis=0)
    # the reference's error per SPAD (standard error of the 4 scrambles' mean), floored
    # at its rms over the SPADs (a slivered SPAD's is many times the rms)
    own = runs.std(axis=0, ddof=1) / 2.0 / ref
    sigma = float(np.sqrt(np.mean(own**2)))
    assert sigma < 5e-3
    got = coverage_background(scene, instrument)
    rel = (got - ref) / ref
    tol = 5.0 * np.maximum(own, sigma) + bias + 1e-3
    assert np.all(np.abs(rel) < tol), (np.max(np.abs(rel) / tol), sigma)
    # over the SPADs: the reference's noise and the pinhole's bias, in quadrature
    assert np.sqrt(np.mean(rel**2)) < 2.0 * np.sqrt(sigma**2 + np.mean(bias**2)) + 1e-3
    assert bias.max() > 4.0 * sigma  # the pinhole's bias is resolved at the worst SPAD
    # over the SPADs: the reference's noise and the pinhole's bias, in quadrature
    assert np.sqrt(np.mean(rel**2)) < 2.0 * np.sqrt(sigma**2 + np.mean(bias**2)) + 1e-3


def test_a_panel_in_front_hides_its_share_of_the_wall(automotive) -> None:
    """A dark panel 2 m in front of the wall, its edges along e1 and e2, covers part
    of the column: the panel's image is a rectangle (the lens maps e1, e2 to the
    sensor's axes), so each SPAD's panel share is the product of two interval overlaps."""
    _config, instrument = automotive
    s, jac = _frame(instrument)
    lay = instrument.layout
    wall = _quad(s, [(-3, -3), (3, -3), (3, 3), (-3, 3)], DISTANCE_M)
    d_panel = 8.0
    px0, px1, py0, py1 = -0.011, 0.024, -0.3, 0.5
    panel = _quad(s, [(px0, py0), (px1, py0), (px1, py1), (px0, py1)], d_panel)
    scene = Scene(
        (SceneObject("wall", wall, lambertian(RHO_A)),
         SceneObject("panel", panel, lambertian(RHO_B))), threads=1,
    )  # fmt: skip
    assert abs(jac[0, 1]) < 1e-9 * abs(jac[0, 0]) and abs(jac[1, 0]) < 1e-9 * abs(jac[1, 1])
    # the panel's image on the sensor: uv = uv0 + J t, t = (X, Y) / D
    ux = np.sort(s.uv0[0] + jac[0, 0] * np.array([px0, px1]) / d_panel)
    uy = np.sort(s.uv0[1] + jac[1, 1] * np.array([py0, py1]) / d_panel)
    p = lay.pitch_m
    c, r = lay.spad_rc[:, 1], lay.spad_rc[:, 0]
    x0, y0 = (c - lay.n_cols / 2) * p, (r - lay.n_rows / 2) * p
    ox = np.clip(np.minimum(x0 + p, ux[1]) - np.maximum(x0, ux[0]), 0.0, None) / p
    oy = np.clip(np.minimum(y0 + p, uy[1]) - np.maximum(y0, uy[0]), 0.0, None) / p
    share = ox * oy
    full = share > 1.0 - 1e-12
    assert ((share > 0) & ~full).sum() >= 8 and full.sum() >= 8
    geometry = background_quadrature(instrument, 2).geometry
    expected = geometry * (RHO_B * share + RHO_A * (1.0 - share)) / math.pi
    got = coverage_background(scene, instrument)
    np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_crossing_faces_are_cut_where_they_meet() -> None:
    """Two unit squares that cross along t1 = 0.25 (their inverse depths equal there):
    each is seen on its own side, half the region each (visible_areas alone)."""
    region_x = np.array([0.0, 1.0, 1.0, 0.0])
    region_y = np.array([0.0, 0.0, 1.0, 1.0])
    qx = np.zeros((2, ck._MAXV))
    qy = np.zeros((2, ck._MAXV))
    for j in range(2):
        qx[j, :4], qy[j, :4] = [-1, 2, 2, -1], [-1, -1, 2, 2]
    nq = np.array([4, 4])
    # 1/s: face 0 = 1 + t1, face 1 = 1.5 - t1: equal at t1 = 0.25
    w = np.array([[1.0, 1.0, 0.0], [1.5, -1.0, 0.0]])
    areas = np.zeros(2)
    unc = np.zeros((ck._MAXU, 3))
    pieces = (np.empty((4, ck._MAXV)), np.empty((4, ck._MAXV)), np.empty(4, np.int64),
              np.zeros(5, np.int64))  # fmt: skip
    work, _ = ck.work_buffers()
    uncovered, _n, ok = ck.visible_areas(
        region_x, region_y, qx, qy, nq, w, np.array([0, 1]), np.zeros(2, np.bool_), areas, unc,
        pieces, work,
    )  # fmt: skip
    assert ok and uncovered == 0.0
    # face 0 is nearer (larger 1/s) where t1 > 0.25
    np.testing.assert_allclose(areas, [0.75, 0.25], rtol=1e-12)


def test_the_scan_path_is_the_estimator(automotive) -> None:
    """``trace_position(background="coverage")`` returns ``coverage_background``'s
    couplings, and an edge neighbour is found for every edge of a closed box."""
    _config, instrument = automotive
    scene, _x0, _k = _edge_scene(instrument, sky=False)
    traced = trace_position(scene, instrument, rays=2000, rng=np.random.default_rng(1),
                            forward_rays=0, background="coverage")  # fmt: skip
    direct = coverage_background(scene, instrument)
    np.testing.assert_array_equal(traced.background_coupling_m2, direct)
    with pytest.raises(ValueError, match="coverage"):
        trace_position(scene, instrument, rays=10, rng=np.random.default_rng(1), background="x")
    box = Scene((SceneObject("b", trimesh.creation.box(), lambertian(0.5)),))
    _tri, adj = scene_faces(box)
    assert (adj >= 0).all() and not (adj == np.arange(12)[:, None]).any()
