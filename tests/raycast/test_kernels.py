"""The numba element kernels agree with the numpy reference ``interact`` of each element."""

from __future__ import annotations

import numpy as np
import pytest

from raycast import _kernels


@pytest.mark.parametrize("which", ["galvo_x", "galvo_y", "oap", "lens"])
def test_kernel_matches_numpy_reference(galvo_instrument, which) -> None:
    elements = {e.name: e for e in galvo_instrument.elements}
    element = elements[which]
    code, row = element.pack()
    rng = np.random.default_rng(3)
    n = 2000
    # rays aimed at the element from 5 cm away, spread over (and beyond) its aperture
    centre = element.centre if hasattr(element, "centre") else element.to_world(
        np.array([2 * element.parent_focal_m, 0.0, element.parent_focal_m]))
    target = centre + rng.uniform(-0.015, 0.015, (n, 3))
    start = target + rng.normal(size=(n, 3)) * 0.05
    d = target - start
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_hint = np.linalg.norm(target - start, axis=1)
    ref = element.interact(start, d, t_hint)
    status, point, direction = _kernels.interact_rays(code, row, start, d, t_hint)
    np.testing.assert_array_equal(status, ref.status)
    np.testing.assert_allclose(point, ref.point, rtol=0, atol=1e-12)
    np.testing.assert_allclose(direction, ref.direction, rtol=0, atol=1e-12)
    assert len(set(status.tolist())) > 1  # the sample exercises more than one outcome


@pytest.mark.parametrize("kind", ["gaussian", "line"])
def test_shade_hits_matches_numpy_brdf_and_beam(bare_instrument, kind: str) -> None:
    from raycast.beam import LineBeam
    from raycast.brdf import Brdf, evaluate_brdf
    from raycast.scene import Scene
    from raycast.targets import plane_target

    beam = bare_instrument.beam
    if kind == "line":  # a narrow fan, so that hits fall both inside and outside it
        beam = LineBeam(beam.origin, beam.direction, np.array([0.0, 1.0, 0.0]), beam.waist_m,
                        beam.divergence_rad, fan_angle_rad=0.004)
    brdf = Brdf(diffuse=0.3, specular=0.2, gloss_exponent=50.0, retro=0.1)
    scene = Scene((plane_target(3.0, brdf, origin=beam.origin, direction=beam.direction,
                                tilt_rad=0.3),))
    rng = np.random.default_rng(4)
    n = 5000
    o = beam.origin + rng.normal(scale=0.002, size=(n, 3))
    d = beam.direction + rng.normal(scale=0.003, size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    geom, prim, _t = scene.embree.intersect(o, d)
    pos, seg, x, normal, value, _so, w_in, dist, diffuse, mirror, _nd = _kernels.shade_hits(
        geom, prim, o, d, *scene.packed_faces, *beam.kernel_params(), 1e-6)
    hits = scene.intersect(o, d)
    assert np.array_equal(pos, np.flatnonzero(hits.hit))
    np.testing.assert_allclose(x, hits.point[pos], rtol=0, atol=1e-12)
    k = len(pos)
    f = evaluate_brdf(np.full(k, 0.3), np.full(k, 0.2), np.full(k, 50.0), np.full(k, 0.1),
                      normal, w_in, -d[pos])
    expected = f * beam.fluence(x) * np.einsum("ij,ij->i", normal, w_in)
    np.testing.assert_allclose(value, expected, rtol=1e-12, atol=0)
    assert np.all(diffuse == 0.3) and np.all(mirror == 0.0)  # glossy is not a delta mirror
    np.testing.assert_allclose(dist, np.linalg.norm(beam.origin - x, axis=1), rtol=1e-14)
    assert value.max() > 0
    if kind == "line":
        assert 0 < np.count_nonzero(value == 0) < k  # the fan's edge cuts the sample


def test_landing_in_the_trace_matches_the_numpy_sensor_plane(galvo_instrument) -> None:
    """``trace(land=True)`` (the kernel's sensor test) == ``SensorPlane.land`` on alive rays."""
    ins = galvo_instrument
    rng = np.random.default_rng(5)
    n = 20_000
    e1, e2 = ins.beam.transverse_axes()
    centre, radius = ins.pupil
    # returns over the pupil from directions spread over (and beyond) the array's field
    r = radius * np.sqrt(rng.random(n))
    phi = 2 * np.pi * rng.random(n)
    pts = centre + (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2
    uv0, jac = ins.image_jacobian
    half = 0.5 * ins.layout.n_cols * ins.layout.pitch_m
    uv = uv0 + rng.uniform(-1.5 * half, 1.5 * half, (n, 2))
    d = ins.direction_of((uv - uv0) @ np.linalg.inv(jac).T)
    res = ins.trace(pts + 0.5 * d, -d, ins.receive, land=True)
    assert res.alive.sum() > 1000
    ref, _uv = ins.sensor.land(res.origin[res.alive], res.direction[res.alive])
    np.testing.assert_array_equal(res.spad[res.alive], ref)
    assert np.all(res.spad[~res.alive] == -1)
    assert (ref >= 0).any() and (ref < 0).any()  # rays both on and beside the array
