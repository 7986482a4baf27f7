"""Each SPAD's background of a line column by the adaptive quadrature (``adaptive_background``).

Against the camera equation of a bare thin lens on a uniform Lambertian wall
(per SPAD, through ``scipy.integrate.dblquad``), and against a high-ray plain
trace and a denser quadrature of every ray (``full_background``, two
independent scrambles) on a textured wall with a sky edge, each reference's
own error measured from its two independent halves. The scrambled nets
against their definition and plain Monte-Carlo; the background kernel against
the receiver paths' kernel.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from raycast import _kernels
from raycast.brdf import Brdf, lambertian, mirror
from raycast.estimator import (
    _radiance_factor,
    _representatives,
    _scrambled_net,
    _surface_offset_m,
    adaptive_background,
    background_quadrature,
    full_background,
    trace_position,
)
from raycast.scene import Scene, SceneObject
from raycast.targets import plane_target
from spadscan.build import instrument_from_config

RHO = 0.4


def test_uniform_wall_gives_every_spad_its_camera_equation(
    automotive, camera_equation, beam_wall
) -> None:
    """A Lambertian wall filling the column's field: each SPAD's coupling equals the
    camera equation (cos^4 falloff across the 120 rows: 3.3 %) within the
    quadrature's bound (the integrand's change across one cell, ~2e-4), where the
    ratio estimator's geometry is off by ~1.2 % rms; the scan's path
    (``trace_position``, with the column's own rays as probes) gives the same."""
    config, instrument = automotive
    scene = beam_wall(instrument, RHO, threads=1)
    expected, bound = camera_equation(config, instrument, RHO)
    assert expected.max() / expected.min() > 1.03  # the falloff the test resolves
    got = adaptive_background(scene, instrument)
    np.testing.assert_allclose(got, expected, rtol=bound)
    assert bound < 5e-4
    every_ray = full_background(scene, instrument, levels=2)  # cells 4 x as large
    np.testing.assert_allclose(every_ray, expected, rtol=4 * bound)
    traced = trace_position(
        scene, instrument, rays=2500, rng=np.random.default_rng(3), forward_rays=0,
        background="adaptive",
    )  # fmt: skip
    np.testing.assert_allclose(traced.background_coupling_m2, got, rtol=1e-12)
    assert background_quadrature(instrument) is background_quadrature(instrument)  # cached


def _textured_wall(instrument, threads: int = 1) -> Scene:
    """A wall 10 m ahead, a checkerboard of 40 mm squares (albedo 0.15 / 0.6, turned
    by 30 deg) whose top edge crosses the column's field (sky above): squares about
    twice a SPAD's footprint (2.2 mrad, 22 mm), so most SPADs straddle an edge."""
    beam = instrument.beam
    axis = beam.direction / np.linalg.norm(beam.direction)
    e1, e2 = beam.transverse_axes()
    side = 0.04
    cos, sin = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    u_axis, v_axis = cos * e1 + sin * e2, -sin * e1 + cos * e2
    n = 60  # squares along each side of the rotated grid: 2.4 m, over the field's 1.3 m
    vertices: list[np.ndarray] = []
    faces: list[list[int]] = []
    albedo: list[float] = []
    for i in range(-n // 2, n // 2):
        for j in range(-n // 2, n // 2):
            corners = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
            base = len(vertices)
            for a, b in corners:
                vertices.append(beam.origin + 10.0 * axis + side * (a * u_axis + b * v_axis))
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
            albedo += [0.15 if (i + j) % 2 else 0.6] * 2
    mesh = trimesh.Trimesh(np.array(vertices), np.array(faces), process=False)
    # the sky edge: drop the faces whose centre lies more than 0.3 m along -e2
    centre = mesh.triangles_center - beam.origin
    keep = centre @ e2 < 0.3
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    brdfs = tuple(lambertian(a) for a, k in zip(albedo, keep, strict=True) if k)
    return Scene((SceneObject("checker", mesh, brdfs),), threads=threads)


def test_textured_wall_within_5_percent_of_a_high_ray_trace(automotive) -> None:
    """Most SPADs straddle checker edges and ~1/3 of them see the sky: against a
    plain trace of 4e6 rays (~8000 per SPAD; its own per-SPAD error, from its
    two independent halves, ~1.3 %), the adaptive estimate's rms error per SPAD
    (the measured rms less the reference's, in quadrature) is under 5 %, and no
    SPAD above 1 % of the mean is left at zero. Errors are relative to
    each SPAD's coupling, or to 1 % of the column's mean where it is smaller (a
    SPAD that sees a sliver of the wall: 100 % of nearly nothing is not an error
    in any rate; ``docs/scan.md``). The ratio estimator (at the same 2500 rays)
    is off by more than 5 % here (the test resolves it)."""
    _config, instrument = automotive
    scene = _textured_wall(instrument)
    halves = [
        trace_position(
            scene, instrument, rays=2_000_000, rng=np.random.default_rng(s), forward_rays=0
        )
        for s in (11, 12)
    ]
    a, b = (h.background_coupling_m2 for h in halves)
    ref = 0.5 * (a + b)
    lit = ref > 0.0
    assert 0.1 < np.mean(~lit) < 0.5  # the sky edge is in the field
    scale = np.maximum(ref, 0.01 * ref.mean())[lit]
    ref_ms = float(np.mean((0.5 * (a - b)[lit] / scale) ** 2))
    assert math.sqrt(ref_ms) < 0.02

    def rms(est: np.ndarray) -> float:
        measured = float(np.mean(((est - ref)[lit] / scale) ** 2))
        return math.sqrt(max(measured - ref_ms, 0.0))

    def column(mode: str) -> np.ndarray:
        r = trace_position(scene, instrument, rays=2500, rng=np.random.default_rng(5),
                           background=mode, forward_rays=0)  # fmt: skip
        return r.background_coupling_m2

    adaptive = column("adaptive")
    assert rms(adaptive) < 0.05
    assert np.all(adaptive[lit & (ref > 0.01 * ref.mean())] > 0.0)
    assert rms(column("ratio")) > 0.05


def test_same_seed_same_numbers_on_any_thread_count(automotive) -> None:
    """The probes are gathered in chunk order: 1 and 2 threads give identical couplings."""
    config, _instrument = automotive
    out = []
    for threads in (1, 2):
        cfg = config.replace("numerics", threads=threads)
        instrument = instrument_from_config(cfg)
        scene = _textured_wall(instrument, threads)
        r = trace_position(scene, instrument, rays=40_000, rng=np.random.default_rng(2),
                           forward_rays=0, background="adaptive")  # fmt: skip
        out.append(r.background_coupling_m2)
    np.testing.assert_array_equal(out[0], out[1])


def test_textured_wall_every_spad_against_a_denser_quadrature(automotive) -> None:
    """Against ``full_background`` at 1024 rays per SPAD, every ray traced, from two
    independent scrambles (whose half-difference gives its own error, ~0.8 % rms
    per SPAD): the scan's estimate (2500 receiver rays as probes, the tree down
    to 256 rays per SPAD) is within 5 % of every SPAD plus three of the
    reference's own sigma, its rms error less the reference's under 2.5 %, where
    the tree at a 10 % error target is off by more (the test resolves the
    target). Errors relative to max(coupling, 1 % of the mean), as above."""
    _config, instrument = automotive
    scene = _textured_wall(instrument)
    a, b = (full_background(scene, instrument, levels=5, seed=s) for s in (1, 2))
    ref = 0.5 * (a + b)
    lit = ref > 0.0
    scale = np.maximum(ref, 0.01 * ref.mean())[lit]
    ref_sigma = math.sqrt(float(np.mean((0.5 * (a - b)[lit] / scale) ** 2)))
    assert ref_sigma < 0.015
    r = trace_position(scene, instrument, rays=2500, rng=np.random.default_rng(5),
                       background="adaptive", forward_rays=0)  # fmt: skip
    err = (r.background_coupling_m2 - ref)[lit] / scale
    assert np.max(np.abs(err)) < 0.05 + 3.0 * ref_sigma
    assert math.sqrt(max(float(np.mean(err**2)) - ref_sigma**2, 0.0)) < 0.025
    coarse = adaptive_background(scene, instrument, rel_error=0.1)
    assert math.sqrt(float(np.mean(((coarse - ref)[lit] / scale) ** 2))) > 0.025


def test_full_quadrature_is_a_reference_that_the_tree_reproduces(automotive) -> None:
    """A negative tolerance splits every cell, zero-factor cells too (the sky: a
    SPAD whose nine pitch rays all see the sky but that is partly lit was left at
    zero before): every ray traced, i.e. ``full_background`` of the same
    quadrature to rounding. The tree (a fraction of those rays) agrees with it
    within 2.5 % rms per SPAD, and exactly where a SPAD sees the sky only; a
    looser error target traces fewer rays."""
    _config, instrument = automotive
    scene = _textured_wall(instrument)
    full = adaptive_background(scene, instrument, tolerance=-1.0)
    np.testing.assert_allclose(full, full_background(scene, instrument), rtol=1e-12, atol=0)
    tree = adaptive_background(scene, instrument)
    lit = full > 0.0
    assert math.sqrt(float(np.mean((tree[lit] / full[lit] - 1.0) ** 2))) < 0.025
    assert np.array_equal(tree[~lit], full[~lit])

    traced = []
    original = _radiance_factor

    def counted(*args):
        traced[-1] += len(args[1])
        return original(*args)

    import raycast.estimator as estimator

    for rel in (0.0, 0.015, 0.1):
        traced.append(0)
        estimator._radiance_factor = counted
        try:
            adaptive_background(scene, instrument, rel_error=rel)
        finally:
            estimator._radiance_factor = original
    assert traced[0] >= traced[1] > traced[2]
    with pytest.raises(ValueError, match="background"):
        trace_position(scene, instrument, rays=10, rng=np.random.default_rng(0), background="x")


@pytest.mark.parametrize("m", [2, 5, 8])
def test_scrambled_nets_hold_one_point_in_every_elementary_box(m: int) -> None:
    """(0, m, 2)-nets: for every split 2^j x 2^(m-j) of the square each box holds one
    point of each set (Niederreiter 1992, def. 4.1), for all sets."""
    pts = _scrambled_net(m, 5, np.random.default_rng(m))
    assert pts.shape == (5, 2**m, 2) and pts.min() >= 0.0 and pts.max() < 1.0
    for j in range(m + 1):
        box = np.floor(pts[..., 0] * 2**j) * 2 ** (m - j) + np.floor(pts[..., 1] * 2 ** (m - j))
        for one in box:
            assert sorted(one.astype(int).tolist()) == list(range(2**m))


def test_scrambled_nets_are_unbiased_and_beat_plain_monte_carlo() -> None:
    """Each point is uniform on the square (Owen 1995): over 400 independent nets of
    256 points the area of the triangle x + 0.7 y < 0.6 (exact 0.6^2 / (2 x 0.7))
    is unbiased within 4 standard errors, and its
    variance is under a quarter of plain Monte-Carlo's p(1-p)/n (an edge's
    scrambled-net variance falls at least as n^(-4/3), He and Wang 2015; about as
    n^(-3/2) here: ~1/20 of plain Monte-Carlo's at n = 256)."""
    pts = _scrambled_net(8, 400, np.random.default_rng(42))
    inside = pts[..., 0] + 0.7 * pts[..., 1] < 0.6
    est = inside.mean(axis=1)
    exact = 0.6**2 / (2.0 * 0.7)
    assert abs(est.mean() - exact) < 4.0 * est.std(ddof=1) / math.sqrt(len(est))
    assert est.var(ddof=1) < 0.25 * exact * (1.0 - exact) / 256


def test_background_kernel_is_the_receiver_kernel_without_the_next_event(automotive) -> None:
    """``_radiance_factor``'s kernel (``background_bounce``) against ``backward_bounce``
    on rays that meet a partly mirroring plate (diffuse 0.2, mirror 0.5) in front of
    the textured wall: the same background terms and mirror chains, bit for bit."""
    _config, instrument = automotive
    wall = _textured_wall(instrument)
    beam = instrument.beam
    plate = plane_target(
        6.0, Brdf(diffuse=0.2, specular=0.5), origin=beam.origin, direction=beam.direction,
        tilt_rad=0.3, size_m=0.4, name="plate",
    )  # fmt: skip
    scene = Scene((*wall.objects, plate), threads=1)
    quad = background_quadrature(instrument, 2)
    o = np.ascontiguousarray(quad.q.reshape(-1, 3))
    d = np.ascontiguousarray(quad.d.reshape(-1, 3))
    embree, faces = scene.embree, scene.packed_faces
    shift = embree.origin_m
    n = len(o)
    out = []
    for kernel in ("background", "backward"):
        ray, weight, bg, path = np.arange(n), np.ones(n), np.zeros(n), np.zeros(n)
        oo, dd = o.copy(), d.copy()
        o32 = np.ascontiguousarray(oo - shift, dtype=np.float32)
        d32 = np.ascontiguousarray(dd, dtype=np.float32)
        chains = 0
        for _ in range(4):
            geom, prim, _t = embree.intersect_local(o32, d32)
            if kernel == "background":
                ray, oo, dd, o32, d32 = _kernels.background_bounce(
                    geom, prim, oo, dd, ray, weight, bg, *faces, 1e-6, shift
                )
            else:
                res = _kernels.backward_bounce(
                    geom, prim, oo, dd, ray, path, weight, bg, *faces,
                    *beam.kernel_params(), 1e-6, shift,
                )  # fmt: skip
                ray, path, oo, dd, o32, d32 = res[6:]
            chains += len(ray)
        out.append((bg, weight, chains))
    assert out[0][2] > 100  # the plate's mirror chains are exercised
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert out[0][2] == out[1][2]


def test_rays_leave_surfaces_far_from_the_scene_centre_without_hitting_them_again() -> None:
    """A mirror (reflectance 0.5) 100 m from the scene's centre, a Lambertian wall
    (0.6) 100 m on the other side: every ray from the centre towards the mirror has
    the radiance factor 0.5 x 0.6 / pi, and a shadow ray from a wall point back to the
    centre is unblocked. Embree's float32 rounds there by ~4 um, so a fixed 1 um
    offset let about half the rays start behind their face and hit it again."""
    z = np.array([0.0, 0.0, 1.0])
    centre = np.zeros(3)
    scene = Scene(
        (
            plane_target(100.0, mirror(0.5), origin=centre, direction=z, name="mirror"),
            plane_target(100.0, lambertian(0.6), origin=centre, direction=-z, name="wall"),
        ),
        threads=1,
    )
    rng = np.random.default_rng(3)
    d = np.column_stack([rng.uniform(-0.02, 0.02, (2000, 2)), np.ones(2000)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    q = np.zeros_like(d)
    factor = _radiance_factor(scene, q, d, None, 4, ())
    np.testing.assert_allclose(factor, 0.5 * 0.6 / math.pi, rtol=1e-12)
    hits = scene.intersect(q, -d)  # the wall
    assert hits.hit.all()
    offset = _surface_offset_m(scene)
    start = hits.point + offset * hits.normal * np.sign(hits.normal @ z)[:, None]
    embree = scene.embree
    blocked = embree.occluded_local(
        np.ascontiguousarray(start - embree.origin_m, dtype=np.float32),
        np.ascontiguousarray(d, dtype=np.float32),
        np.ascontiguousarray(hits.t - 2.0 * offset, dtype=np.float32),
    )
    assert not blocked.any()


def test_each_cell_of_the_tree_is_represented_by_a_uniform_point_of_it() -> None:
    """``_representatives``: every cell's representative lies in it, the child that
    holds its parent's keeps it, and over 4096 pitch cells of 4 x 4 finest cells the
    pitch cells' and the quarter cells' representatives are uniform over the 16 and 4
    finest cells (chi-square, 15 and 3 degrees of freedom, below the 1e-4 quantile:
    a point in the corner, as before, puts all of them in one)."""
    from scipy.stats import chi2

    px = py = 64
    rep = _representatives(2, px, py, np.random.default_rng(11))
    for lv, (a, b) in enumerate(rep):
        s = 4 >> lv
        assert ((a // s) == np.arange(a.shape[0])[:, None]).all()
        assert ((b // s) == np.arange(b.shape[1])[None, :]).all()
        if lv:
            pa, pb = rep[lv - 1]
            parent_a = np.repeat(np.repeat(pa, 2, 0), 2, 1)
            parent_b = np.repeat(np.repeat(pb, 2, 0), 2, 1)
            inside = (parent_a // s == np.arange(a.shape[0])[:, None]) & (
                parent_b // s == np.arange(b.shape[1])[None, :]
            )
            assert (a[inside] == parent_a[inside]).all() and (b[inside] == parent_b[inside]).all()
    a0, b0 = rep[0]
    counts = np.bincount(((a0 % 4) * 4 + b0 % 4).ravel(), minlength=16)
    assert ((counts - 256.0) ** 2 / 256.0).sum() < chi2.isf(1e-4, 15)
    a1, b1 = rep[1]
    counts = np.bincount(((a1 % 2) * 2 + b1 % 2).ravel(), minlength=4)
    n = a1.size / 4
    assert ((counts - n) ** 2 / n).sum() < chi2.isf(1e-4, 3)
