"""``calibrate.refine_sst`` where the SST covariance at the fitted point is not positive
definite with the jitter term (issue 12, docs/calibration.md, The SST skew's pulls).

Term 1 of the chain covariance (``expected._sst_cov``) shifts both samples by the jitter,
``p_c`` and term 2 do not, so at reordered phase skews (neighbouring samples ~50 ps apart)
the matrix can be indefinite; without the jitter it is the covariance of the un-jittered
outputs. On the ``--plan sst`` skew file of seed 0 the dark black run's covariance at the
fit had least eigenvalue -2.6 (diagonal 5400), +0.009 without the jitter; ``refine_sst``
kept the believed-covariance fit there (sigma_s 151.16 +- 0.37 ps against 152.34, pull
-3.2) and now refits on the jitter-free one (152.56 +- 0.28, +0.77).
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from expected.architectures import BinGrid
from expected.macro_pixel import solve_macro_pixel
from expected.noise import sst_difference_covariance
from spadscan import calibrate as cal
from tdc.params import TdcParams
from tests.expected.test_sst_cov_skew import BIN, _flux, _spad


def _reordered_skew(seed: int) -> tuple[float, ...]:
    """+-152 ps in a random order with 5 ps of noise (``bench_calibrate``'s draw of seed 0
    on the lab bin, as a fit returns it): neighbours of opposite sign swap order."""
    rng = np.random.default_rng(seed)
    sk = 152e-12 * rng.permutation(np.repeat([1.0, -1.0], 8)) + rng.normal(0.0, 5e-12, 16)
    return tuple(sk - sk.mean())


def test_the_covariance_without_jitter_is_positive_definite_at_reordered_skews() -> None:
    """A bright return (100 photons a cycle, ``tests/expected/test_sst_cov_skew``), three
    reordered skews: the differenced covariance without the jitter has a Cholesky factor
    at each (least eigenvalues measured 0.46-0.48, 1000 cycles), the jittered one is
    indefinite at one of them (-0.59): the case ``refine_sst`` falls back for (this line
    goes when term 1's jitter is made consistent with term 2 and ``p_c``)."""
    spad = _spad()
    sol = solve_macro_pixel(_flux(spad), spad)
    assert sol.spad is not None and sol.spad.jitter_fwhm_s > 0.0
    plain = dataclasses.replace(sol.spad, jitter_fwhm_s=0.0)
    least = []
    for seed in (0, 1, 2):
        tdc = TdcParams(bin_s=BIN, window_s=40e-9, sst_bits=5, sst_skew_s=_reordered_skew(seed))
        grid = BinGrid.from_tdc(tdc)
        np.linalg.cholesky(sst_difference_covariance(sol, tdc, grid, 1000, spad=plain))
        least.append(np.linalg.eigvalsh(sst_difference_covariance(sol, tdc, grid, 1000))[0])
    assert min(least) < 0.0, least


def test_refine_sst_falls_back_to_the_covariance_without_jitter(monkeypatch) -> None:
    """Where the jittered covariance at the fitted point fails, the run is whitened with the
    jitter-free one and the fit repeated (values and errors the refit's), not kept."""

    @dataclasses.dataclass
    class _Sst:
        run: Any
        sst_whitener: Any = dataclasses.field(default_factory=lambda: np.eye(1))
        calls: list[bool] = dataclasses.field(default_factory=list)

        def prepare_sst(self, nuisance: Any, effects: Any, *, jitter: bool = True) -> None:
            self.calls.append(jitter)
            if jitter:
                raise np.linalg.LinAlgError("Matrix is not positive definite")

    def fit_of(value: float) -> cal.Fit:
        return cal.Fit(
            effects=(("ghost", {"delay_s": value, "ratio": 0.3}),),
            nuisance={"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0},
            values={"0.ghost.delay_s": value},
            errors={"0.ghost.delay_s": 1e-11},
            statistic=1.0,
            per_run={},
            n_free=1,
            valid=True,
            calls=1,
            free=("0.ghost.delay_s",),
            covariance=np.eye(1) * 1e-22,
        )

    refit = fit_of(3.1e-9)
    seen: list[Any] = []

    def fake_fit(models: Any, *args: Any, **kwargs: Any) -> cal.Fit:
        seen.append(models)
        return refit

    monkeypatch.setattr(cal, "fit", fake_fit)
    model = _Sst(SimpleNamespace(architecture="sst"))
    out = cal.refine_sst([model], fit_of(3.0e-9))  # type: ignore[list-item]
    assert out.values == refit.values and out.statistic == 1.0
    assert len(seen) == 1 and seen[0][0].calls == [True, False]
    assert out.effects[0][1]["delay_s"] == pytest.approx(3.1e-9)
