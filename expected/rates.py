r"""Triggering-carrier counts per time step of the cycle, from a ``PhotonFlux`` and ``SpadParams``.

The Monte-Carlo (``detector``, docs/detector.md section 3.1) fires an armed,
fully biased SPAD :math:`i` with the Poisson rate

.. math:: r_i(t) = \eta_i\,(s_i(t) + b_i) + D_i, \qquad \eta_i = PDP \times FF \times r_i,

(:math:`r_i` the relative PDP of the flat-field map where the detector has one),

with :math:`s_i` the incident signal rate, piecewise constant on the flux's
fine grid(s) and periodic in the laser period :math:`T` (grids that start
before 0 or run past :math:`T` wrap; overlapping rows add), :math:`b_i` the
background and :math:`D_i` the DCR. The chain needs its integral over each
step :math:`[o + k\,\Delta, o + (k+1)\,\Delta)` of a grid of :math:`n`
steps, :math:`\Delta = T/n`, starting at the origin :math:`o`:

.. math:: R_{ik} = \eta \sum_m \big[\Phi_i(o + (k+1)\Delta + mT) - \Phi_i(o + k\Delta + mT)\big]
          + (\eta b_i + D_i)\,\Delta,

:math:`\Phi_i` the cumulative signal of a row (piecewise linear: exact for the
piecewise-constant rate), summed over the windings :math:`m` that meet the row.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from expected import _kernels

if TYPE_CHECKING:
    from detector.params import SpadParams
    from optics.flux import PhotonFlux

__all__ = ["carrier_counts", "signal_counts"]


def signal_counts(flux: PhotonFlux, n_steps: int, origin_s: float = 0.0) -> np.ndarray:
    """(n_spad, n_steps) float: incident signal photons per step of the periodic grid [-].

    Parameters
    ----------
    flux : optics.PhotonFlux
        Dense or row form.
    n_steps : int
        Steps per laser period [-].
    origin_s : float
        Start of step 0 within the cycle [s].
    """
    period = float(flux.period_s)
    n_spad = int(flux.layout.n_spad)
    out = np.zeros((n_spad, n_steps))
    if flux.n_t == 0:
        return out
    dt = period / n_steps
    nodes = origin_s + dt * np.arange(n_steps + 1)
    spads = flux.row_spad_index()
    t0s = flux.row_t0_s()
    rates = np.asarray(flux.signal_rate_cps, dtype=np.float64)
    n_t = rates.shape[1]
    # rows on one grid start are done together: the cumulative signal of each row,
    # interpolated at the nodes of every winding that meets the grid
    for t0 in np.unique(t0s):
        sel = np.flatnonzero((t0s == t0) & np.any(rates > 0.0, axis=1))
        if sel.size == 0:
            continue
        end = t0 + n_t * flux.dt_s
        m_lo = int(np.floor((t0 - nodes[-1]) / period))
        m_hi = int(np.ceil((end - nodes[0]) / period))
        _kernels.add_signal_rows(
            np.ascontiguousarray(rates[sel]), np.ascontiguousarray(spads[sel], dtype=np.int64),
            nodes, float(t0), float(flux.dt_s), period, m_lo, m_hi, out,
        )  # fmt: skip
    return out


def carrier_counts(
    flux: PhotonFlux, spad: SpadParams, n_steps: int, origin_s: float = 0.0
) -> np.ndarray:
    r"""(n_spad, n_steps) float: expected triggering carriers per step on a fully armed SPAD [-].

    :math:`R_{ik}` of the module notes: :math:`\eta` x (signal + background) + DCR,
    integrated over each step of ``n_steps`` per period from ``origin_s``.
    """
    n_spad = int(flux.layout.n_spad)
    dt = float(flux.period_s) / n_steps
    eta = spad.detection_efficiency * _relative_pdp(spad, n_spad)
    const = eta * np.asarray(flux.background_rate_cps, dtype=np.float64) + spad.dcr_per_spad(n_spad)
    return eta[:, None] * signal_counts(flux, n_steps, origin_s) + const[:, None] * dt


def _relative_pdp(spad: SpadParams, n_spad: int) -> np.ndarray:
    """(n_spad,) relative PDP of each SPAD (the flat-field map ``spad.pdp_relative`` of
    ``detector.pdp_map``). It scales the photon carriers, not the dark counts."""
    from detector.pdp_map import relative_pdp_per_spad

    rel = relative_pdp_per_spad(spad, n_spad)
    return np.ones(n_spad) if rel is None else np.asarray(rel, dtype=np.float64)
