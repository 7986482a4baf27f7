"""The ``multi_event`` model's crosstalk cascades against the Monte-Carlo: the SPAD edges
the OR sees (an OR width of 0.1 ps, no converter dead time, so that a prompt crosstalk
edge merges with its source's and nothing else is lost; ``benchmarks/
multi_event_closure.py --variants``).

Table II crosstalk, passive SPADs, 5 photons on the 4 x 4 macro-pixel, 200 x 3000
cycles; tolerance 4 of the Monte-Carlo's standard errors. Measured on these batches
(model / Monte-Carlo - 1, in its errors):

    case                               s23's model   this model
    SPAD edges the OR sees, 10 klux    -8.8          -0.4
    SPAD edges the OR sees, 100 klux   -8.9          +1.2

(s23: one crosstalk generation; this model two.) The totals with the converter's OR
width and dead time on the same batches: -7.6 / -8.1 sigma on s23's model, -2.1 /
-3.0 sigma on this one, whose OR blocking still takes the SPADs as independent (its
share of the edges -0.087 +- 0.016 % at 100 klux; docs/expected.md, "The crosstalk
closure"): not a test here.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

import detector
from detector.params import SpadParams
from expected.architectures import BinGrid, expected_multi_event
from expected.macro_pixel import solve_macro_pixel
from expected.validation import gaussian_flux
from raycast.sensor import SensorLayout
from tdc.multi_event import MultiEventParams, multi_event
from tdc.params import TdcParams

PERIOD = 1 / 12e6
LAYOUT = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)  # one macro-pixel
TDC = TdcParams(bin_s=250e-12, window_s=80e-9, sst_bits=4)
SPAD = SpadParams(
    pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9, dead_time_model="passive",
    pulse_width_s=0.0, dcr_cps=65.0, afterpulse_prob=0.0, afterpulse_tau_s=20e-9,
    crosstalk_h=0.03021, crosstalk_v=0.01087, crosstalk_d=0.00725, jitter_fwhm_s=0.0,
)  # fmt: skip
_ME = MultiEventParams.from_tdc(TDC)
CONVERTERS = {
    "edges": dataclasses.replace(_ME, or_width_s=1e-13, dead_time_s=0.0),  # the SPAD edges
}
BACKGROUND = {"10klux": 1.8e6, "100klux": 1.8e7}  # detected per SPAD [1/s]


@functools.cache
def _run(light: str) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Per converter: the Monte-Carlo's totals per batch and the model's, per cycle."""
    flux = gaussian_flux(LAYOUT, SPAD, period_s=PERIOD, signal_photons=5.0, delay_s=20e-9,
                         background_cps=BACKGROUND[light],
                         weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    n = 3000
    mc: dict[str, list[float]] = {k: [] for k in CONVERTERS}
    for child in np.random.SeedSequence(31).spawn(200):
        ev = detector.simulate(flux, SPAD, n_cycles=n, rng=np.random.default_rng(child),
                               threads=1)  # fmt: skip
        for k, p in CONVERTERS.items():
            mc[k].append(multi_event(ev, p).counts[0].sum() / n)
    sol = solve_macro_pixel(flux, SPAD, max_step_s=TDC.bin_s)
    grid = BinGrid.from_tdc(TDC)
    model = {k: float(expected_multi_event(sol, p, grid).sum()) for k, p in CONVERTERS.items()}
    return {k: np.asarray(v) for k, v in mc.items()}, model


def _pull(x: np.ndarray, model: float) -> tuple[float, float]:
    """(model / mean - 1, its error from the batches)."""
    return model / x.mean() - 1.0, float(x.std(ddof=1) / np.sqrt(x.size) / x.mean())


@pytest.mark.parametrize("light", sorted(BACKGROUND))
def test_the_spad_edges_the_or_sees_carry_the_crosstalk_cascades(light: str) -> None:
    """A crosstalk avalanche fires its own neighbours: the targets' deadness takes every
    generation (the OR merges the prompt crosstalk edges with their sources)."""
    mc, model = _run(light)
    rel, err = _pull(mc["edges"], model["edges"])
    assert abs(rel) < 4.0 * err, (rel, err)


def test_a_solution_with_more_generations_is_the_one_solved_with_them() -> None:
    """``with_crosstalk_generations`` solves lazily what ``crosstalk_iterations`` solves:
    the same chains, bit for bit; with as many or fewer generations it is the solution."""
    flux = gaussian_flux(LAYOUT, SPAD, period_s=PERIOD, signal_photons=5.0, delay_s=20e-9,
                         background_cps=1.8e6, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    one = solve_macro_pixel(flux, SPAD)
    three = solve_macro_pixel(flux, SPAD, crosstalk_iterations=3)
    lazy = one.with_crosstalk_generations(3)
    assert lazy.crosstalk_iterations == 3 and lazy is one.with_crosstalk_generations(3)
    np.testing.assert_array_equal(lazy.edge, three.edge)
    np.testing.assert_array_equal(lazy.carriers, three.carriers)
    assert not np.array_equal(one.edge, three.edge)
    assert three.with_crosstalk_generations(2) is three
