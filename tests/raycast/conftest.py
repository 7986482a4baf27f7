"""Fixtures for the raycast tests: the lab instrument with and without galvos, the
automotive preset's config and instrument (one thread), the camera equation per SPAD, and
the Lambertian wall it holds for."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy import integrate

from raycast.estimator import background_quadrature
from spadscan.build import instrument_from_config
from spadscan.config import load_config, resolve_config


def _lab_config(*sets: str):
    return resolve_config(load_config("lab", None, list(sets)))


@pytest.fixture(scope="session")
def lab_config():
    """Factory: the lab preset with ``--set`` overrides."""
    return _lab_config


@pytest.fixture(scope="session")
def bare_config():
    return _lab_config("galvo.enabled=false")


@pytest.fixture(scope="session")
def galvo_config():
    return _lab_config()


@pytest.fixture(scope="session")
def bare_instrument(bare_config):
    return instrument_from_config(bare_config)


@pytest.fixture(scope="session")
def galvo_instrument(galvo_config):
    return instrument_from_config(galvo_config)


@pytest.fixture(scope="module")
def automotive():
    """The automotive preset (one thread) and its instrument, one per test module."""
    config = resolve_config(load_config("automotive", None, ["numerics.threads=1"]))
    return config, instrument_from_config(config)


def _camera_equation(
    config, instrument, rho: float, levels: int | None = None
) -> tuple[np.ndarray, float]:
    r"""Per SPAD: :math:`T \rho/\pi \, A \int\!\!\int_\text{SPAD} \cos^4\theta \, dx\,dy / f^2`
    (the camera equation of a thin lens, its sensor in the focal plane), and the
    largest relative change of :math:`\cos^4\theta = (1 + t^2)^{-2}` across one cell of
    the per-SPAD geometry's quadrature at ``levels`` (which bounds its error per SPAD)."""
    lay = instrument.layout
    f = config.receiver.lens_focal_length_m
    area = math.pi * config.receiver.lens_diameter_m**2 / 4.0
    h = lay.pitch_m / f  # one SPAD in tangent units
    out = np.empty(lay.n_spad)
    for i, (r, c) in enumerate(lay.spad_rc):
        x0, y0 = (c - lay.n_cols / 2) * h, (r - lay.n_rows / 2) * h
        out[i], _ = integrate.dblquad(
            lambda y, x: (1.0 + x * x + y * y) ** -2, x0, x0 + h, y0, y0 + h, epsrel=1e-10
        )
    t_max = math.hypot(lay.n_cols / 2 * h, lay.n_rows / 2 * h)
    quadrature = (
        background_quadrature(instrument)
        if levels is None
        else (background_quadrature(instrument, levels))
    )
    cell = h / quadrature.pitch_cells
    variation = 4.0 * t_max * cell / (1.0 + t_max**2) * math.sqrt(2.0)
    return instrument.receive_transmission * rho / math.pi * area * out, variation


@pytest.fixture(scope="session")
def camera_equation() -> Callable[..., tuple[np.ndarray, float]]:
    """``camera_equation(config, instrument, rho, levels=None)``: see :func:`_camera_equation`."""
    return _camera_equation


def _beam_wall(instrument, rho: float, **scene_kw):
    """A Lambertian wall of reflectivity ``rho``, 40 m wide, 12 m along the beam and facing
    it: it fills the column's field (the scene of the camera-equation tests)."""
    from raycast.brdf import lambertian
    from raycast.scene import Scene
    from raycast.targets import plane_target

    beam = instrument.beam
    wall = plane_target(
        12.0, lambertian(rho), origin=beam.origin, direction=beam.direction, size_m=40.0
    )
    return Scene((wall,), **scene_kw)


@pytest.fixture(scope="session")
def beam_wall() -> Callable[..., object]:
    """``beam_wall(instrument, rho, **scene_kw)``: see :func:`_beam_wall`."""
    return _beam_wall
