"""Expected histograms without Monte-Carlo noise (issue 11).

The deterministic counterpart of ``detector`` -> ``tdc`` for one macro-pixel:
the periodic steady state of every SPAD as a Markov chain in the time since its
last avalanche (``spad_chain``), first-order crosstalk and jitter
(``macro_pixel``), the four architectures on any bin grid (``architectures``)
and the noise model a fit needs (``noise``). See ``docs/expected.md``.

    from expected import BinGrid, expected_histograms
    hists = expected_histograms(flux, spad, tdc, "all", n_cycles=10_000)
"""

from expected.architectures import (
    EXPECTED_ARCHITECTURES,
    BinGrid,
    expected_coincidence,
    expected_first_photon,
    expected_multi_event,
    expected_sst,
    sst_moments,
)
from expected.histograms import expected_histograms
from expected.macro_pixel import MacroPixelSolution, solve_macro_pixel
from expected.noise import (
    GofResult,
    architecture_gof,
    chi2_test,
    multinomial_covariance,
    poisson_covariance,
    sst_covariance,
    sst_difference,
    sst_difference_covariance,
    sst_level_covariance,
    whitening,
)
from expected.spad_chain import SpadSolution, chain_tables, solve_spad

__all__ = [
    "EXPECTED_ARCHITECTURES",
    "BinGrid",
    "GofResult",
    "MacroPixelSolution",
    "SpadSolution",
    "architecture_gof",
    "chain_tables",
    "chi2_test",
    "expected_coincidence",
    "expected_first_photon",
    "expected_histograms",
    "expected_multi_event",
    "expected_sst",
    "multinomial_covariance",
    "poisson_covariance",
    "solve_macro_pixel",
    "solve_spad",
    "sst_covariance",
    "sst_difference",
    "sst_difference_covariance",
    "sst_level_covariance",
    "sst_moments",
    "whitening",
]
