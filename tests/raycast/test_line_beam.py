"""The line laser and the instrument pose: energy, the far-field law per macro-pixel, rigidity."""

from __future__ import annotations

import numpy as np
import pytest

from raycast.beam import LineBeam
from raycast.brdf import lambertian
from raycast.estimator import centre_rays, trace_position
from raycast.geometry import Pose
from raycast.scene import Scene
from raycast.targets import plane_target

FAN_RAD = 0.2618  # the automotive preset's 15 deg line


def _line(instrument, fan_rad: float = FAN_RAD) -> LineBeam:
    b = instrument.beam
    return LineBeam(
        b.origin, b.direction, np.array([0.0, 1.0, 0.0]), b.waist_m, b.divergence_rad, fan_rad
    )


def test_line_fluence_integrates_to_the_pulse_energy() -> None:
    """Energy through the plane z = const is 1: int F (z / r) dA (module docstring of beam)."""
    beam = LineBeam(
        np.zeros(3),
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
        waist_m=1e-3,
        divergence_rad=2e-3,
        fan_angle_rad=FAN_RAD,
    )
    z = 20.0
    w = np.hypot(1e-3, 2e-3 * z)
    u = np.linspace(-4 * w, 4 * w, 801)
    v = np.linspace(-1.02 * z * beam.fan_tan, 1.02 * z * beam.fan_tan, 4001)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    pts = np.stack([uu, vv, np.full_like(uu, z)], axis=-1).reshape(-1, 3)
    r = np.linalg.norm(pts, axis=1)
    f = beam.fluence(pts) * z / r
    total = np.trapezoid(np.trapezoid(f.reshape(uu.shape), v, axis=1), u)
    # the top-hat edge falls between grid nodes: quadrature error ~ one cell of 2 z tan(phi)
    assert total == pytest.approx(1.0, abs=2 * (v[1] - v[0]) / (2 * z * beam.fan_tan))


def test_line_samples_follow_the_fluence() -> None:
    """Sampled rays: uniform in tangent along the line, Gaussian sigma = theta / 2 across."""
    beam = LineBeam(
        np.zeros(3),
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
        waist_m=0.0,
        divergence_rad=2e-3,
        fan_angle_rad=FAN_RAD,
    )
    n = 200_000
    _o, d = beam.sample(n, rng=np.random.default_rng(1))
    tv, tu = d[:, 1] / d[:, 2], d[:, 0] / d[:, 2]
    assert np.all(np.abs(tv) <= beam.fan_tan)
    # uniform on [-T, T]: variance T^2 / 3, standard error of a variance ~ sqrt(4/5 / n) T^2 / 3
    t2 = beam.fan_tan**2
    assert np.var(tv) == pytest.approx(t2 / 3, abs=4 * np.sqrt(0.8 / n) * t2 / 3)
    assert np.std(tu) == pytest.approx(1e-3, rel=4 / np.sqrt(2 * n))


def test_line_on_a_far_plane_gives_each_row_its_share(automotive, line_range_equation) -> None:
    """Lambertian plane at R, normal incidence: each macro-pixel row receives its share

    of the line (``line_range_equation`` in tests/conftest.py: cos^4 over the row's
    tangent range, over the fan's 2 tan phi).
    """
    config, instrument = automotive
    distance, rho = 100.0, 0.5
    beam = _line(instrument)
    scene = Scene(
        (
            plane_target(
                distance, lambertian(rho), origin=beam.origin, direction=beam.direction, size_m=60.0
            ),
        ),
        threads=1,
    )
    resp = trace_position(
        scene, instrument, rays=120_000, rng=np.random.default_rng(3), illumination=beam
    )
    ratio = resp.power_ratio_per_macro_pixel()
    err = resp.signal_std_error
    expected = line_range_equation(instrument, rho, distance, beam.fan_tan)
    # 4 sigma per row (30 rows), 3 sigma on their sum (rows are disjoint tallies)
    assert np.all(np.abs(ratio - expected) <= 4 * err)
    assert ratio.sum() == pytest.approx(expected.sum(), abs=3 * np.sqrt(np.sum(err**2)))
    assert err.max() < 0.04 * expected.min()  # resolves a 16 % error per row, 2 % in sum


def test_pose_is_a_rigid_motion(automotive) -> None:
    """Turning the instrument and the scene together changes nothing (same seed)."""
    _config, instrument = automotive
    beam = _line(instrument)
    pose = Pose.azimuth_elevation(np.deg2rad(30.0), np.deg2rad(4.0), np.array([0.5, -1.0, 2.0]))
    brdf = lambertian(0.3)
    here = Scene(
        (
            plane_target(
                40.0, brdf, origin=beam.origin, direction=beam.direction, tilt_rad=0.4, size_m=30.0
            ),
        ),
        threads=1,
    )
    there = Scene(
        (
            plane_target(
                40.0,
                brdf,
                origin=pose.points(beam.origin),
                direction=pose.directions(beam.direction),
                tilt_rad=0.4,
                size_m=30.0,
            ),
        ),
        threads=1,
    )
    a = trace_position(here, instrument, rays=8000, rng=np.random.default_rng(5), illumination=beam)
    b = trace_position(
        there, instrument, rays=8000, rng=np.random.default_rng(5), illumination=beam, pose=pose
    )
    np.testing.assert_allclose(
        b.power_ratio_per_macro_pixel(), a.power_ratio_per_macro_pixel(), rtol=1e-6
    )
    np.testing.assert_allclose(b.truth.range_m, a.truth.range_m, rtol=1e-9)
    o, d = centre_rays(instrument, pose)
    np.testing.assert_allclose(d, pose.directions(centre_rays(instrument)[1]), atol=1e-15)
    assert np.allclose(o, pose.points(instrument.pupil[0]))


def test_kernel_fluence_equals_the_numpy_line_beam_off_axis() -> None:
    """shade_hits' line-beam branch against LineBeam.fluence at oblique points across the

    full 15 deg fan (where the r / z factor reaches 1 / cos(7.5 deg)), Lambertian plane."""
    from raycast import _kernels

    beam = LineBeam(
        np.array([0.007, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
        1e-3,
        2e-3,
        FAN_RAD,
    )
    rho = 0.4
    scene = Scene(
        (
            plane_target(
                30.0,
                lambertian(rho),
                origin=np.zeros(3),
                direction=np.array([0.0, 0.0, 1.0]),
                size_m=40.0,
            ),
        ),
        threads=1,
    )
    rng = np.random.default_rng(2)
    n = 4000
    tv = rng.uniform(-1.1, 1.1, n) * beam.fan_tan
    tu = rng.normal(scale=1.5e-3, size=n)
    d = np.stack([tu, tv, np.ones(n)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.zeros((n, 3))
    geom, prim, _t = scene.embree.intersect(o, d)
    pos, _seg, x, normal, value, *_ = _kernels.shade_hits(
        geom, prim, o, d, *scene.packed_faces, *beam.kernel_params(), 1e-6
    )
    w_in = beam.origin - x
    w_in /= np.linalg.norm(w_in, axis=1, keepdims=True)
    expected = rho / np.pi * beam.fluence(x) * np.einsum("ij,ij->i", normal, w_in)
    np.testing.assert_allclose(value, expected, rtol=1e-12, atol=0)
    lit = value > 0
    assert 0.5 < lit.mean() < 0.99  # both sides of the fan's edges are sampled
    r_over_z = np.linalg.norm(x - beam.origin, axis=1) / (x[:, 2] - beam.origin[2])
    assert r_over_z[lit].max() > 1.007  # the oblique factor is exercised
