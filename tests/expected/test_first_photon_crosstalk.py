"""The ``first_photon`` model with crosstalk against the Monte-Carlo: the window's first ns.

At the window's start a SPAD may be dead from an avalanche a neighbour of its own
macro-pixel fired (prompt crosstalk in the cycle before), so the first passage starts
from the steady state with all crosstalk; within the window, before the first edge,
no SPAD of the macro-pixel had an edge to fire its neighbours, so it runs with the
carriers without their crosstalk (``MacroPixelSolution.first_edge_survival``).

Twice Table II's crosstalk, 100 klux, a 20 ns cycle (the window 10 ns, 0.5 signal
photons at 5 ns) on the 4 x 4 macro-pixel, 50 x 20 000 cycles; the probability of a
first edge in the window's first ns, tolerance 4 of the Monte-Carlo's standard errors.
Measured on these batches (model / Monte-Carlo - 1, in its errors):

    dead-time model    s24's start (no own crosstalk)    this start (all crosstalk)
    passive            +2.25 % (+12.9)                    -0.13 % (-0.7)
    non-paralyzable    +1.92 % (+13.3)                    +0.29 % (+2.0)

What is left (100 x 20 000 cycles, docs/expected.md "first_photon with crosstalk"):
non-paralyzable high by the start state's missing cascade generations, passive low
(crosstalk fired by avalanches that make no edge, left out of the first passage).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import detector
from detector.params import SpadParams
from expected.architectures import BinGrid, expected_first_photon
from expected.macro_pixel import solve_macro_pixel
from expected.validation import gaussian_flux
from raycast.sensor import SensorLayout
from tdc.first_photon import FirstPhotonParams, first_photon
from tdc.params import TdcParams

PERIOD = 20e-9
LAYOUT = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)  # one macro-pixel
TDC = TdcParams(bin_s=250e-12, window_s=10e-9, sst_bits=4)
FIRST_BINS = 4  # the window's first ns


@functools.cache
def _run(model: str) -> tuple[np.ndarray, float]:
    """The Monte-Carlo's probability per batch of a first edge in the first ns, and the model's."""
    spad = SpadParams(
        pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9, dead_time_model=model,
        pulse_width_s=0.0, dcr_cps=65.0, afterpulse_prob=0.0, afterpulse_tau_s=20e-9,
        crosstalk_h=2 * 0.03021, crosstalk_v=2 * 0.01087, crosstalk_d=2 * 0.00725,
        jitter_fwhm_s=0.0,
    )  # fmt: skip
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=0.5, delay_s=5e-9,
                         background_cps=1.8e7, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    p = FirstPhotonParams.from_tdc(TDC)
    n = 20000
    mc = []
    for child in np.random.SeedSequence(4242).spawn(50):
        ev = detector.simulate(flux, spad, n_cycles=n, rng=np.random.default_rng(child),
                               threads=1)  # fmt: skip
        mc.append(first_photon(ev, p).counts[0][:FIRST_BINS].sum() / n)
    sol = solve_macro_pixel(flux, spad, max_step_s=TDC.bin_s)
    model_p = float(expected_first_photon(sol, p, BinGrid.from_tdc(TDC))[:FIRST_BINS].sum())
    return np.asarray(mc), model_p


@pytest.mark.parametrize("model", ["passive", "nonparalyzable"])
def test_the_first_edges_see_the_deadness_crosstalk_left_at_the_window_start(model: str) -> None:
    mc, model_p = _run(model)
    err = mc.std(ddof=1) / np.sqrt(mc.size)
    assert abs(model_p - mc.mean()) < 4.0 * err, (model_p / mc.mean() - 1.0, err / mc.mean())
