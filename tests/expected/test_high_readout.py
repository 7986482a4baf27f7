"""The chain's read-out of the output level at the cell that the output's end cuts
(``expected.spad_chain.high_weights``), against the closed form of a lone pulse.

An output high for ``h`` after each rising edge is high at ``t`` with probability
:math:`\\int_{t-h}^{t} \\epsilon(u)\\,du` when no two pulses overlap (rates low against
``1/h``). For a Gaussian return that is a difference of normal CDFs. Read with the
ages uniform within the cut cell, the level's end errs by the midpoint rule's
second-order term, :math:`f(1-f)\\Delta^2 \\epsilon'/2` (the SST timing offset of
docs/calibration.md, SST timing); read with the slope, by a third-order term.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.special import ndtr

from detector.params import SpadParams
from expected.spad_chain import chain_tables, fixed_pulse_high, high_weights, solve_spad

PERIOD = 1 / 12e6
N_STEPS = 334  # the lab's 249.5 ps chain step
DT = PERIOD / N_STEPS
T_RETURN, SIGMA = 20e-9, 4e-9 / 2.3548  # a 4 ns FWHM return


def _spad(model: str, **kw: float) -> SpadParams:
    base = dict(
        pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9, dead_time_model=model,
        pulse_width_s=0.0, dcr_cps=0.0, afterpulse_prob=0.0, afterpulse_tau_s=20e-9,
        crosstalk_h=0.0, crosstalk_v=0.0, crosstalk_d=0.0, jitter_fwhm_s=0.0,
    )  # fmt: skip
    base.update(kw)
    return SpadParams(**base)


def _cdf(t: np.ndarray) -> np.ndarray:
    return ndtr((t - T_RETURN) / SIGMA)


def _per_step(total: float) -> np.ndarray:
    """Expected events per step of a Gaussian return of ``total`` events (exact integrals)."""
    edges = np.arange(N_STEPS + 1) * DT
    return total * np.diff(_cdf(edges))


def _exact_level(total: float, h_s: float) -> np.ndarray:
    """P(high) at the step instants k dt: the events in (t - h, t] [-]."""
    t = np.arange(N_STEPS) * DT
    return total * (_cdf(t) - _cdf(t - h_s))


def _plain(h_s: float, n_cells: int) -> np.ndarray:
    return np.clip((h_s - np.arange(n_cells) * DT) / DT, 0.0, 1.0)


def _predicted_plain_error(total: float, h_s: float) -> float:
    """The largest error of the plain read-out: f(1-f)/2 dt^2 max|eps'| [-]."""
    f = h_s / DT - np.floor(h_s / DT)
    slope = total / (SIGMA**2 * np.sqrt(2 * np.pi)) * np.exp(-0.5)  # max |eps'| [1/s^2]
    return 0.5 * f * (1 - f) * DT**2 * slope


def test_high_weights_integrate_a_linear_age_density_exactly() -> None:
    """Cell masses of a density a + b x (x in cells); every cut, also at a 249.5 ps step."""
    for h in (3.2, 3.5, 7.9, 40.08):
        n = int(np.ceil(h)) + 3
        m = 2.0 + 0.3 * (np.arange(n) + 0.5)
        exact = 2.0 * h + 0.3 * h**2 / 2
        assert high_weights(h, 1.0, n) @ m == pytest.approx(exact, rel=1e-13)
    # no cut cell: the plain shares
    assert high_weights(10 * DT, DT, 14).tolist() == _plain(10 * DT, 14).tolist()


@pytest.mark.parametrize("width_s", [3.12e-9, 3.03e-9, 2.97e-9])
def test_a_fixed_pulse_level_is_the_integral_of_its_edges(width_s: float) -> None:
    """``fixed_pulse_high`` on the exact per-step edges of a Gaussian return: within 15 % of
    the plain read-out's error, which itself is its predicted f(1-f) dt^2 eps'/2."""
    spad = _spad("passive", pulse_width_s=width_s)
    tables = chain_tables(spad, DT)
    edge = _per_step(0.01)
    exact = _exact_level(0.01, width_s)
    err = np.abs(fixed_pulse_high(edge, tables) - exact).max()
    plain = dataclasses.replace(tables, hf=_plain(width_s, tables.n_cells))
    err_plain = np.abs(fixed_pulse_high(edge, plain) - exact).max()
    assert err_plain == pytest.approx(_predicted_plain_error(0.01, width_s), rel=0.2)
    assert err < 0.15 * err_plain


@pytest.mark.parametrize("model", ["nonparalyzable", "passive"])
@pytest.mark.parametrize("dead_time_s", [10e-9, 10.104e-9])
def test_the_chain_level_after_a_return_is_the_integral_of_its_avalanches(
    model: str, dead_time_s: float
) -> None:
    """A SPAD that sees 1e-5 carriers a cycle (every avalanche an edge to 1e-5, the level
    ``int_{t-t_d}^t r`` to 1e-5 relative): the chain's level within 15 % of the plain
    read-out's error, and that error as predicted. The non-paralyzable hazard starts
    inside the cut cell (``h = t_d``)."""
    spad = _spad(model, dead_time_s=dead_time_s)
    tables = chain_tables(spad, DT)
    rk = _per_step(1e-5)
    exact = _exact_level(1e-5, dead_time_s)
    high = solve_spad(rk, tables, tol=1e-14).high
    plain = dataclasses.replace(tables, hf=_plain(dead_time_s, tables.n_cells))
    high_plain = solve_spad(rk, plain, tol=1e-14).high
    err, err_plain = np.abs(high - exact).max(), np.abs(high_plain - exact).max()
    predicted = _predicted_plain_error(1e-5, dead_time_s)
    assert err_plain == pytest.approx(predicted, rel=0.2)
    assert err < 0.15 * err_plain
