"""Physical and mathematical constants, defined once for every package.

``C_M_S`` is exact by the SI definition of the metre and ``H_J_S``, Planck's
constant, exact by that of the kilogram (SI 2019; CODATA 2018, the same floats as
``scipy.constants.c`` and ``scipy.constants.h``, without importing scipy.constants
and the array-API layer it loads); ``FWHM_PER_SIGMA`` is the full width at half maximum of
a Gaussian in units of its standard deviation, :math:`2\\sqrt{2\\ln 2}`.
"""

from __future__ import annotations

import math

__all__ = ["C_M_S", "FWHM_PER_SIGMA", "H_J_S"]

C_M_S = 299_792_458.0  # speed of light in vacuum [m/s]
H_J_S = 6.62607015e-34  # Planck constant [J s]
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))  # 2.3548... [-]
