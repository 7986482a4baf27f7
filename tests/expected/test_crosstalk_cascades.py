"""Crosstalk cascades of the chain solution (``solve_macro_pixel(crosstalk_iterations=k)``)
against the branching process's mean, and the generations an SST calibration uses.

Under a constant rate low against ``1 / t_d`` every SPAD is armed when a crosstalk
carrier reaches it, so each avalanche of SPAD ``a`` fires SPAD ``b`` with the Table II
probability ``p_ab`` and the avalanche rates are the mean of a multi-type branching
process (Galton-Watson): :math:`\\nu = (I - P^T)^{-1}\\nu_0`, the primaries
:math:`\\nu_0` plus every generation of their offspring. ``k`` re-solutions give the
first ``k`` generations, :math:`\\sum_{g \\le k} (P^T)^g \\nu_0`.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from detector.params import SpadParams
from expected.architectures import BinGrid, expected_sst
from expected.macro_pixel import solve_macro_pixel
from expected.validation import gaussian_flux
from raycast.sensor import SensorLayout
from spadscan import calibrate as cal
from tdc.params import TdcParams

PERIOD = 1 / 12e6
LAYOUT = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)  # one macro-pixel


def _spad() -> SpadParams:
    return SpadParams(
        pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9,
        dead_time_model="nonparalyzable", pulse_width_s=0.0, dcr_cps=0.0,
        afterpulse_prob=0.0, afterpulse_tau_s=20e-9, crosstalk_h=0.03021,
        crosstalk_v=0.01087, crosstalk_d=0.00725, jitter_fwhm_s=0.0,
    )  # fmt: skip


def test_cascade_generations_converge_to_the_branching_process_mean() -> None:
    spad = _spad()
    rate = 1e3  # detected background a SPAD [1/s]: dead-time losses ~1e-5
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=0.0, delay_s=20e-9,
                         background_cps=rate)  # fmt: skip
    sols = {k: solve_macro_pixel(flux, spad, crosstalk_iterations=k) for k in (1, 2, 3)}
    p = sols[1].crosstalk_in
    assert p is not None
    nu0 = np.full(16, rate * PERIOD)  # primary avalanches a cycle
    exact = np.linalg.solve(np.eye(16) - p.T, nu0)
    rel = {k: np.abs(s.avalanche.sum(axis=1) / exact - 1).max() for k, s in sols.items()}
    # the k-th partial sum is off by the generations beyond it: m^(k+1) / (1 - m), m the
    # largest row sum of P (8 neighbours, 0.166)
    m = float(p.sum(axis=1).max())
    for k, r in rel.items():
        assert r < 1.2 * m ** (k + 1) / (1 - m) + 1e-4, (k, r)
    assert rel[1] > 0.5 * float(np.abs(p.T @ p.T @ nu0 / exact).max()), rel  # k=1 misses it


def test_an_sst_run_is_solved_with_the_cascades(monkeypatch) -> None:
    """``RunModel`` solves an SST run with ``SST_CROSSTALK_ITERATIONS`` generations, the
    other architectures with the first; at a bright return with Table II crosstalk the
    generations move the SST histogram by far more than the solver's tolerance."""
    spad = dataclasses.replace(_spad(), dead_time_model="passive", dcr_cps=65.0)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=40.0, delay_s=20e-9)
    tdc = TdcParams(bin_s=250e-12, window_s=40e-9, sst_bits=4)
    grid = BinGrid.from_tdc(tdc)
    first, cascades = (
        expected_sst(solve_macro_pixel(flux, spad, crosstalk_iterations=k), tdc, grid)
        for k in (1, cal.SST_CROSSTALK_ITERATIONS)
    )
    assert np.abs(cascades - first).max() > 1e-3 * first.max()

    seen: list[int] = []

    class _Solved(Exception):
        pass

    def solve(*args: object, **kw: int) -> None:
        seen.append(kw["crosstalk_iterations"])
        raise _Solved

    monkeypatch.setattr("expected.macro_pixel.solve_macro_pixel", solve)
    for arch in ("sst", "first_photon"):
        run = SimpleNamespace(architecture=arch, bin_s=grid.bin_s, t0_s=0.0,
                              histogram=np.zeros(grid.n_bins))  # fmt: skip
        model = cal.RunModel(run, SimpleNamespace(spad=spad, tdc=tdc), None, 0)  # type: ignore[arg-type]
        model.flux = lambda *a, **k: flux  # type: ignore[method-assign]
        with pytest.raises(_Solved):
            model.expected(dict(cal._NUISANCE_START))
    assert seen == [cal.SST_CROSSTALK_ITERATIONS, 1]
