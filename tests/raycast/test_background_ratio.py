"""The per-SPAD background of a line column: the receiver's geometry and the ratio estimator.

``background_geometry`` (a stratified quadrature of each SPAD's etendue share)
is tested against plain Monte-Carlo landing with independent uniforms, per
SPAD, with the Monte-Carlo's own standard errors; ``background_ratio`` is
exact where every SPAD sees one Lambertian surface, and agrees with the plain
estimator's array total within its error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from raycast import _kernels
from raycast.estimator import (
    _APPROACH_M,
    _PupilSampling,
    background_geometry,
    background_ratio,
    trace_position,
)

RHO = 0.4


def _plain_landing(instrument, n, seed):
    """Per SPAD: the plain estimate of its etendue share and its standard error."""
    s = _PupilSampling.of(instrument)
    u = np.random.default_rng(seed).random((n, 4))
    _q, start, d, measure = _kernels.pupil_rays(
        u, s.centre, s.radius_m, s.e1, s.e2, s.axis, s.uv0, s.inv_jacobian, s.half_m,
        _APPROACH_M,
    )  # fmt: skip
    spad, res = instrument.land(start, -d)
    landed = spad >= 0
    x = measure[landed] * res.throughput[landed] * instrument.filter_transmission  # per ray
    n_spad = instrument.layout.n_spad
    m1 = np.bincount(spad[landed], x, minlength=n_spad) / n
    m2 = np.bincount(spad[landed], x * x, minlength=n_spad) / n
    return m1, np.sqrt((m2 - m1**2) / n)


def test_geometry_equals_plain_landing_per_spad(automotive) -> None:
    """Every SPAD's quadrature against 150 000 independent rays (~7 % s.e. each):
    the z-scores have unit variance (no SPAD off by more than the quadrature's
    ~1.3 % adds) and no common bias."""
    _config, instrument = automotive
    geometry = background_geometry(instrument)
    assert background_geometry(instrument) is geometry  # cached on the instrument
    plain, se = _plain_landing(instrument, 150_000, seed=3)
    n_spad = geometry.size
    assert np.all(geometry > 0.0) and np.all(se > 0.0)
    z = (geometry - plain) / se
    assert np.mean(z**2) < 1.0 + 5.0 * math.sqrt(2.0 / n_spad)
    assert abs(z.sum()) / math.sqrt(n_spad) < 4.0
    # the whole array: the quadrature's total against the plain total
    total_se = math.sqrt(float(np.sum(se**2)))
    assert abs(geometry.sum() - plain.sum()) < 4.0 * total_se


def test_ratio_is_exact_on_one_surface_and_keeps_the_total(automotive, beam_wall) -> None:
    """A Lambertian wall filling the column's field: each SPAD's ratio estimate is
    G_i rho / pi from a few rays (the plain estimator's per-SPAD spread is ~47 %),
    no SPAD is left without background, and the array total equals the plain one
    within the plain estimate's standard error (binomial landing, as in
    test_estimator.test_background_coupling_matches_etendue)."""
    _config, instrument = automotive
    scene = beam_wall(instrument, RHO)
    kw = {"rays": 2500, "rng": np.random.default_rng(8), "forward_rays": 0}
    ratio = trace_position(scene, instrument, background="ratio", **kw)
    kw["rng"] = np.random.default_rng(8)
    plain = trace_position(scene, instrument, **kw)
    geometry = background_geometry(instrument)
    expected = geometry * RHO / math.pi
    np.testing.assert_allclose(ratio.background_coupling_m2, expected, rtol=1e-12)
    spread = np.std(plain.background_coupling_m2 / expected)
    assert spread > 0.3  # what the ratio removes
    # the plain total is a count of the rays landing on the array: s.e. ~ 1/sqrt(rays)
    rel_se = 1.0 / math.sqrt(2500)
    total = plain.background_coupling_m2.sum()
    assert expected.sum() == pytest.approx(total, rel=4 * rel_se)


def test_ratio_fills_a_spad_no_ray_reached_from_its_macro_pixel() -> None:
    from raycast.sensor import SensorLayout

    lay = SensorLayout(n_rows=4, n_cols=2, pitch_m=1e-5, macro_size=2)  # two macro-pixels
    bg = np.array([0.1, 0.3, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
    w = np.array([1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    got = background_ratio(bg, w, np.full(8, 2.0), lay)
    macro = lay.macro_of_spad
    own = macro[2]
    assert got[2] == pytest.approx(2.0 * bg[macro == own].sum() / w[macro == own].sum())
    # a macro-pixel without rays takes the array's mean reflectance
    empty = macro != own
    assert np.allclose(got[empty], 2.0 * bg.sum() / w.sum())
