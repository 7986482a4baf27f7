"""The expected model's hand-written numba interpolants against scipy's own.

``expected._kernels`` re-implements three library routines in numba for speed (the
expected histogram's 5 ms budget, issue 11): the PCHIP of a cumulative sum, the
periodic cubic spline and the periodic convolution. Each is checked here against the
library routine it replaces, on random inputs, to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline, PchipInterpolator

from expected import _kernels


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pchip_cumulative_is_scipys_pchip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    per_step = rng.exponential(1.0, 40)
    per_step[[5, 6, 20]] = 0.0  # flat steps: PCHIP's zero-derivative branch
    per_step[30:33] *= 50.0  # a jump: the shape-preserving limiter
    cum = np.concatenate([[0.0], np.cumsum(per_step)])
    x = np.sort(rng.uniform(0.0, per_step.size, 500))
    x = np.concatenate([x, [0.0, float(per_step.size)], np.arange(per_step.size + 1.0)])
    ref = PchipInterpolator(np.arange(per_step.size + 1.0), cum)(x)
    got = _kernels.pchip_cumulative(per_step, x)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * cum[-1])


@pytest.mark.parametrize("n", [3, 17, 333])
def test_periodic_spline_is_scipys_periodic_cubic_spline(n: int) -> None:
    rng = np.random.default_rng(n)
    y = rng.normal(size=(4, n))
    x = rng.uniform(0.0, n, 300)
    nodes = np.arange(n + 1.0)
    for row, got in zip(y, _kernels.periodic_spline(y, x), strict=True):
        ref = CubicSpline(nodes, np.append(row, row[0]), bc_type="periodic")(x)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(row).max())


def test_periodic_convolve_is_a_sum_of_rolls() -> None:
    rng = np.random.default_rng(7)
    x = rng.normal(size=(3, 50))
    shift = np.array([0, 1, 7, 49, 53, -2], dtype=np.int64)
    weight = rng.uniform(size=shift.size)
    ref = sum(w * np.roll(x, s, axis=1) for s, w in zip(shift, weight, strict=True))
    np.testing.assert_allclose(_kernels.periodic_convolve(x, shift, weight), ref, atol=1e-13)


@pytest.mark.parametrize("module", ["_kernels", "_sst_cov"])
def test_the_kernels_compile_no_error_message(module: str) -> None:
    """No slice of ``expected._kernels`` or ``expected._sst_cov`` is assigned from an
    array, and no lazily typed helper is called with a literal int
    (``tests/spadscan/test_jit_cache.py``'s check): numba would compile its
    shape-mismatch message (``str`` of tuples) on each process's first call even with a
    warm cache (~3.6 CPU-s on calibrate's path, measured in ``_kernels``), and a helper
    once more for ``Literal[int]``."""
    import importlib
    import importlib.util
    from pathlib import Path

    here = Path(__file__).resolve().parent
    spec = importlib.util.spec_from_file_location(
        "_jit_habits", here.parent / "spadscan" / "test_jit_cache.py"
    )
    assert spec is not None and spec.loader is not None
    habits = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(habits)
    path = importlib.import_module(f"expected.{module}").__file__
    assert path is not None
    assert habits._compile_habits(Path(path).read_text(encoding="utf-8")) == []
