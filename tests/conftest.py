"""Shared pytest setup: ``--run-slow`` opts in to tests marked ``slow``; under
pytest-xdist, numba's cache saves are serialised across the workers."""

from __future__ import annotations

import fcntl
import functools
import os
import tempfile

import pytest


def _serialise_numba_cache_saves() -> None:
    """Make numba's cache save (index, then data file) one step across processes.

    ``IndexDataCacheFile.save`` reads the index, picks the first free data-file
    name, writes the index, then the data. Two workers saving *different*
    signatures of one function at once can both pick the same name, and in one
    ordering the index maps the later signature to the other's machine code
    (numba issues #4807, #10128). The suite's two workers compile cold kernels at
    the same time, so the save holds an exclusive lock; a save takes milliseconds.
    """
    from numba.core import caching

    save = caching.IndexDataCacheFile.save
    if getattr(save, "_spadscan_locked", False):
        return
    lock_path = os.path.join(tempfile.gettempdir(), f"spadscan-numba-cache-{os.getuid()}.lock")

    @functools.wraps(save)
    def locked_save(self, key, data):  # type: ignore[no-untyped-def]
        with open(lock_path, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                return save(self, key, data)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    locked_save._spadscan_locked = True  # type: ignore[attr-defined]
    caching.IndexDataCacheFile.save = locked_save  # type: ignore[method-assign]


if os.environ.get("PYTEST_XDIST_WORKER"):
    _serialise_numba_cache_saves()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-slow", action="store_true", help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def line_range_equation():
    r"""The far-field power ratio of each macro-pixel row of a Lambertian plane under a line.

    Returns ``per_row(instrument, reflectivity, distance_m, fan_tan) -> (n_macro,)``:

    .. math:: p_k = \frac{\rho T A}{\pi R^2} \frac{1}{2 \tan\phi}
              \int_{t_k}^{t_{k+1}} \frac{dt}{(1 + t^2)^2}

    The line is uniform in the tangent t along it and each row's field holds
    the whole Gaussian across it; the plane's radiance reaches the pupil with
    cos^4 of the off-axis angle (distance^2, foreshortening of the patch and of
    the aperture), :math:`(1 + t^2)^{-2}`, whose integral is
    :math:`t / (2 (1 + t^2)) + \arctan(t) / 2`. The rows' edges are their
    sensor edges over the (ideal, f tan) lens's focal length.
    """
    import numpy as np

    def per_row(instrument, reflectivity: float, distance_m: float, fan_tan: float):
        layout = instrument.layout
        f_eff = np.sqrt(abs(np.linalg.det(instrument.image_jacobian[1])))
        side = layout.macro_size * layout.pitch_m
        edges = (np.arange(layout.n_macro + 1) - layout.n_macro / 2) * side / f_eff
        primitive = edges / (2 * (1 + edges**2)) + np.arctan(edges) / 2
        base = (
            reflectivity
            * instrument.receive_transmission
            * instrument.effective_area_m2()
            / (np.pi * distance_m**2)
        )
        return base * np.diff(primitive) / (2 * fan_tan)

    return per_row
