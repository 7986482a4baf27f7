"""The crosstalk pairs' term of the SST level covariance to first order in the link (issue 12).

A crosstalk avalanche on a neighbour is one more carrier there; the covariance it adds
between two SPADs' outputs is the source's output-avalanche covariance times the
target's response to that carrier (``sst_level_covariance(crosstalk="response")``,
``expected._sst_cov.carrier_response``). Counting each pair of rising edges as two new
pulses (``crosstalk="edge"``, s21-s23) overcounts where the outputs are likely high
already: the null chi2/dof of a bright return with Table II crosstalk was 0.961 +- 0.011
(200 replicas, ``benchmarks/null_pvalues.py``), with the response 0.995.

The check here is on the direction where the two models differ most: the generalised
eigenvector of the two covariances (of the merged, differenced histogram) with the largest
ratio, chosen from the models alone. Along it the Monte-Carlo's variance (about its own
mean: the mean model's error does not enter) must be the response model's, within four
of its standard errors, and not the edge model's (4.3 times it).
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

import detector
import tdc as tdc_mod
from detector.params import SpadParams
from expected.architectures import BinGrid
from expected.macro_pixel import solve_macro_pixel
from expected.noise import merge_matrix, sst_difference, sst_difference_covariance
from expected.validation import gaussian_flux
from raycast.sensor import SensorLayout
from tdc.params import TdcParams

LAYOUT = SensorLayout(n_rows=3, n_cols=3, pitch_m=15e-6, macro_size=3)
TDC = TdcParams(bin_s=250e-12, window_s=40e-9, sst_bits=4)
REPLICAS, CYCLES = 150, 200
# the lab preset's SPAD (Table II: 5 % PDP, 10 ns passive dead time, crosstalk 3.0 / 1.1 /
# 0.7 %), a bright return on 9 SPADs in the dark
SPAD = SpadParams(
    pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9,
    dead_time_model="passive", pulse_width_s=0.0, dcr_cps=65.0, afterpulse_prob=0.0,
    afterpulse_tau_s=20e-9, crosstalk_h=0.03021, crosstalk_v=0.01087,
    crosstalk_d=0.00725, jitter_fwhm_s=150e-12,
)  # fmt: skip


def test_the_crosstalk_response_is_the_monte_carlos_covariance() -> None:
    flux = gaussian_flux(LAYOUT, SPAD, period_s=1 / 12e6, signal_photons=40.0, delay_s=12e-9,
                         background_cps=0.0, weights=np.linspace(0.6, 1.4, 9))  # fmt: skip
    grid = BinGrid.from_tdc(TDC)
    sol = solve_macro_pixel(flux, SPAD)
    covs = {k: sst_difference_covariance(sol, TDC, grid, CYCLES, crosstalk=k)
            for k in ("response", "edge")}  # fmt: skip
    a = merge_matrix(np.diag(covs["response"]), 25.0)
    c_new, c_old = (a @ covs[k] @ a.T for k in ("response", "edge"))
    lam, vec = linalg.eigh(c_old, c_new)  # v^T C_new v = 1, v^T C_old v = lam
    top = int(np.argmax(np.abs(np.log(lam))))  # the edge model's largest excess (4.3)
    proj = vec[:, top] @ a
    z = []
    for child in np.random.SeedSequence(5).spawn(REPLICAS):
        ev = detector.simulate(flux, SPAD, n_cycles=CYCLES, rng=np.random.default_rng(child),
                               threads=1)  # fmt: skip
        z.append(
            proj @ sst_difference(tdc_mod.run_architectures(ev, TDC, ["sst"])["sst"].counts[0])
        )
    new = float(np.var(z, ddof=1))  # in units of the response model's variance
    old = new / float(lam[top])  # in the edge model's
    se = np.sqrt(2.0 / (REPLICAS - 1))  # of a Gaussian variance estimate, relative
    assert abs(new - 1.0) < 4.0 * se, (new, old, se)
    assert abs(old - 1.0) > 4.0 * se, (new, old, se)
