r"""``photon_flux``: an ``OpticalResponse`` and the radiometry -> incident photon rates.

The signal on SPAD :math:`s` is the optical impulse response (energy fraction of
the transmitted pulse against round-trip delay, from ``raycast``) convolved with
the laser's pulse shape and scaled by the photons per pulse; the background is
the traced ambient coupling times the in-band irradiance, in photons/s
(docs/architecture.md, Conventions). Instrument non-idealities (stray light, ghost)
enter as extra delay samples before the convolution.

Time grid: rows
---------------
Bins of width :math:`\Delta t` = ``time_step_s`` on edges that are integer
multiples of :math:`\Delta t` (time zero = pulse centre lies on an edge, so
grids of different scan positions line up). The flux comes in rows
(:class:`optics.flux.PhotonFlux`, row form): the samples of each macro-pixel,
sorted by delay, are split into *clusters* wherever two consecutive delays are
more than the pulse kernel's length apart (and, to bound a row's length, where
a cluster would span more than that length), and every cluster gives one row
per SPAD that has samples in it, with its own start. A row spans its cluster's
delays from the smallest minus the pulse's leading support (4 FWHM) to the
largest plus its trailing support (4 FWHM, plus :math:`\tau \ln(f / 10^{-12})`
for a tailed pulse), rounded out to whole bins (see
:func:`optics.pulse.pulse_support_s`); all rows have the length of the longest
(zero-padded). Whatever pulse energy lies beyond either end (at most ~1e-12) is
added to the end bin, so energy is conserved exactly. A scan column with
returns from 10 m to 200 m thus costs rows x (pulse span + spread within a
cluster), a few hundred bins each, instead of n_spad x the whole 1.3 us.
Rows of one SPAD add (``PhotonFlux.dense`` shows the sum on one grid).

Times within the cycle
----------------------
The flux is the periodic steady state of a free-running receiver: a return
whose delay exceeds the period arrives in a later cycle, so every delay is
reduced modulo ``period_s`` before gridding. The grid may therefore start
before 0 (the leading edge of a return or stray reflection near zero delay)
and end after ``period_s``; a consumer reads the time of a fine bin modulo
``period_s``.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from optics.ambient import AmbientParams
from optics.filter import FilterParams
from optics.flux import PhotonFlux
from optics.instrument import InstrumentParams
from optics.laser import LaserParams
from optics.pulse import pulse_fractions, pulse_support_s
from spadbase.constants import C_M_S, H_J_S
from spadbase.errors import ConfigError, ParameterError, check_range
from spadbase.jit import KERNEL

if TYPE_CHECKING:
    from raycast.response import OpticalResponse
    from raycast.sensor import SensorLayout

__all__ = ["background_rate_cps", "instrument_samples", "photon_flux", "pulse_kernel"]


def pulse_kernel(laser: LaserParams, time_step_s: float) -> tuple[int, np.ndarray]:
    r"""The laser pulse as energy fractions on bins ``[j dt, (j + 1) dt)``.

    Parameters
    ----------
    laser : LaserParams
        Pulse shape, FWHM and tail.
    time_step_s : float
        Bin width :math:`\Delta t` [s].

    Returns
    -------
    j_lo : int
        Index of the first bin: it starts at ``j_lo * time_step_s`` [-].
    kernel : (n_k,) float
        Pulse energy fraction in each bin; sums to 1 up to float error [-].

    Notes
    -----
    Bins cover :func:`optics.pulse.pulse_support_s` rounded out to whole bins;
    the first and last bins extend to :math:`\mp\infty`, so no energy is lost.
    """
    t_lo, t_hi = pulse_support_s(laser)
    j_lo = math.floor(t_lo / time_step_s)
    j_hi = math.ceil(t_hi / time_step_s)
    edges = time_step_s * np.arange(j_lo, j_hi + 1, dtype=np.float64)
    edges[0], edges[-1] = -np.inf, np.inf
    return j_lo, pulse_fractions(edges, laser)


def instrument_samples(
    layout: SensorLayout, instrument: InstrumentParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Stray-light returns as weighted delay samples, spread evenly over each macro-pixel.

    Parameters
    ----------
    layout : SensorLayout
        The SPAD array: every macro-pixel receives each stray return.
    instrument : InstrumentParams
        ``stray_delays_s`` [s] and ``stray_power_ratios`` (energy on one
        macro-pixel / transmitted energy) [-].

    Returns
    -------
    spad : (k,) int
        SPAD index of each sample.
    delay_s : (k,) float
        Delay after the pulse centre [s].
    fraction : (k,) float
        Energy fraction of the transmitted pulse on that SPAD's pitch cell [-].

    Notes
    -----
    Stray return :math:`j` puts :math:`r_j / M^2` on every SPAD, with :math:`M`
    = ``layout.macro_size``, so that each macro-pixel receives :math:`r_j`: an
    internal reflection defocused over the sensor, as no geometry of it is known.
    """
    n_spad = layout.n_spad
    ratios = np.asarray(instrument.stray_power_ratios, dtype=np.float64)
    delays = np.asarray(instrument.stray_delays_s, dtype=np.float64)
    spad = np.tile(np.arange(n_spad), ratios.size)
    delay_s = np.repeat(delays, n_spad)
    fraction = np.repeat(ratios / layout.macro_size**2, n_spad)
    return spad, delay_s, fraction


def background_rate_cps(
    coupling_m2: np.ndarray, ambient: AmbientParams, band_filter: FilterParams
) -> np.ndarray:
    r"""Incident ambient photon rate on each SPAD.

    Parameters
    ----------
    coupling_m2 : (n_spad,) float
        Ambient power on each SPAD per unit irradiance on the scene, receive-path
        efficiencies (filter transmission included) already applied [m^2].
    ambient : AmbientParams
        In-band irradiance on the scene, :math:`E` [W/m^2].
    band_filter : FilterParams
        The passband; its centre sets the ambient photon energy.

    Returns
    -------
    (n_spad,) float
        Background photon rate [photons/s].

    Notes
    -----
    .. math:: B_s = \frac{C_s\, E\, \lambda_c}{h c}

    with :math:`\lambda_c` = ``band_filter.center_m``: for a spectrum flat
    across the band, the mean photon energy is that at the band centre. The
    irradiance is in-band by definition (:mod:`optics.ambient`), so no
    bandwidth factor appears.
    """
    photon_energy_j = H_J_S * C_M_S / band_filter.center_m
    return np.asarray(coupling_m2, dtype=np.float64) * (ambient.irradiance_w_m2 / photon_energy_j)


def _scaled(rate: np.ndarray, factor: float) -> np.ndarray:
    """``rate * factor``; the array itself at 1 (the default stays bit-identical)."""
    return rate if factor == 1.0 else rate * float(factor)


def _check_response(response: OpticalResponse) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n_spad = response.layout.n_spad
    spad = np.asarray(response.signal_spad)
    delay = np.asarray(response.signal_delay_s, dtype=np.float64)
    fraction = np.asarray(response.signal_fraction, dtype=np.float64)
    if not (
        spad.ndim == delay.ndim == fraction.ndim == 1 and spad.size == delay.size == fraction.size
    ):
        raise ConfigError(
            "response.signal_spad, signal_delay_s and signal_fraction must be 1-d and of one length"
        )
    if spad.size and not np.issubdtype(spad.dtype, np.integer):
        raise TypeError("response.signal_spad must be an integer array")
    if spad.size and (spad.min() < 0 or spad.max() >= n_spad):
        bad = spad[(spad < 0) | (spad >= n_spad)][0]
        raise ParameterError("response.signal_spad", int(bad), 0, n_spad - 1)
    for key, values in (("response.signal_delay_s", delay), ("response.signal_fraction", fraction)):
        bad = ~np.isfinite(values) | (values < 0)
        if bad.any():
            raise ParameterError(key, float(values[bad][0]), 0.0, None)
    coupling = np.asarray(response.background_coupling_m2, dtype=np.float64)
    if coupling.shape != (n_spad,):
        raise ConfigError(
            f"response.background_coupling_m2 has shape {coupling.shape}, expected ({n_spad},)"
        )
    bad = ~np.isfinite(coupling) | (coupling < 0)
    if bad.any():
        raise ParameterError("response.background_coupling_m2", float(coupling[bad][0]), 0.0, None)
    return spad.astype(np.intp), delay, fraction


def _sample_order(spad: np.ndarray, node: np.ndarray, macro_of_spad: np.ndarray) -> np.ndarray:
    """The order of the samples by macro-pixel, then node, ties in input order (stable).

    numpy's stable argsort, outside the kernel: numba's ``argsort(kind="mergesort")``
    costs ~3.5 s of compilation on a cold cache (issue 15) for a sort numpy does at
    once; a stable sort's permutation is unique, so the order is the kernel's of old.
    """
    if not node.size:
        return np.empty(0, np.int64)
    n_lo = node.min()
    span = node.max() - n_lo + 1
    key = macro_of_spad[spad] * span + (node - n_lo)
    return np.argsort(key, kind="stable").astype(np.int64, copy=False)


@njit(**KERNEL)
def _rows(spad, node, macro_of_spad, order, gap, max_span):  # pragma: no cover - numba
    """Clusters and rows of the samples.

    Samples are taken in ``order`` (by macro-pixel, then node: :func:`_sample_order`);
    a new cluster starts at a new
    macro-pixel, after a gap of more than ``gap`` nodes, or where the cluster
    would span more than ``max_span`` nodes. Every (SPAD, cluster) pair is a row,
    numbered here in order of first appearance.

    Returns ``(cid, c_lo, c_hi, row, row_spad, row_cluster)``: each ordered
    sample's cluster, each cluster's first and last node,
    each ordered sample's row, and each row's SPAD and cluster.
    """
    n = node.shape[0]
    n_spad = macro_of_spad.shape[0]
    cid = np.empty(n, np.int64)
    lo = np.empty(n, np.int64)
    hi = np.empty(n, np.int64)
    row = np.empty(n, np.int64)
    row_spad = np.empty(n, np.int64)
    row_cluster = np.empty(n, np.int64)
    last = np.full(n_spad, -1, np.int64)  # the cluster of each SPAD's current row
    row_of = np.empty(n_spad, np.int64)
    c = -1
    n_rows = 0
    prev_macro = -1
    prev_node = 0
    for q in range(n):
        k = order[q]
        s = spad[k]
        m = macro_of_spad[s]
        nd = node[k]
        if c < 0 or m != prev_macro or nd - prev_node > gap or nd - lo[c] > max_span:
            c += 1
            lo[c] = nd
        hi[c] = nd
        cid[q] = c
        prev_macro = m
        prev_node = nd
        if last[s] != c:
            last[s] = c
            row_of[s] = n_rows
            row_spad[n_rows] = s
            row_cluster[n_rows] = c
            n_rows += 1
        row[q] = row_of[s]
    return (cid, lo[: c + 1].copy(), hi[: c + 1].copy(), row,
            row_spad[:n_rows].copy(), row_cluster[:n_rows].copy())  # fmt: skip


@njit(**KERNEL)
def _deposit_convolve(row, off, a, weight, row_nodes, kernel, n_t):  # pragma: no cover - numba
    """Rows of ``sum_k w_k [(1 - a_k) K(i - m_k) + a_k K(i - m_k - 1)]``: each sample split
    linearly between its two grid nodes, then every node convolved with the kernel.

    ``row`` and ``off`` give each sample's row and node within the row,
    ``row_nodes`` the nodes of each row (its cluster's span + 2).
    """
    n_rows = row_nodes.shape[0]
    n_k = kernel.shape[0]
    width = 0
    for r in range(n_rows):
        width = max(width, row_nodes[r])
    binned = np.zeros((n_rows, width))
    for k in range(row.shape[0]):
        binned[row[k], off[k]] += weight[k] * (1.0 - a[k])
        binned[row[k], off[k] + 1] += weight[k] * a[k]
    # four nodes per pass over a row (one read-modify-write per four products):
    # out[i] += b0 K[i - o] + b1 K[i - o - 1] + b2 K[i - o - 2] + b3 K[i - o - 3]
    kp = np.zeros(n_k + 6)
    for j in range(n_k):  # not kp[3 : 3 + n_k] = kernel: numba's slice assignment compiles
        kp[3 + j] = kernel[j]  # its shape-mismatch message (str of tuples), ~3.6 CPU-s cold
    out = np.zeros((n_rows, n_t))
    for r in range(n_rows):
        nn = row_nodes[r]
        for o in range(0, nn, 4):
            v0 = binned[r, o]
            v1 = binned[r, o + 1] if o + 1 < nn else 0.0
            v2 = binned[r, o + 2] if o + 2 < nn else 0.0
            v3 = binned[r, o + 3] if o + 3 < nn else 0.0
            if v0 == 0.0 and v1 == 0.0 and v2 == 0.0 and v3 == 0.0:
                continue
            # past n_t only the zero nodes beyond the row's last would land
            seg = out[r, o : min(o + n_k + 3, n_t)]  # 1-d view: the loop vectorises
            for j in range(seg.shape[0]):
                seg[j] += v0 * kp[j + 3] + v1 * kp[j + 2] + v2 * kp[j + 1] + v3 * kp[j]
    return out


def photon_flux(
    response: OpticalResponse,
    laser: LaserParams,
    ambient: AmbientParams,
    band_filter: FilterParams,
    instrument: InstrumentParams | None = None,
    *,
    time_step_s: float = 50e-12,
) -> PhotonFlux:
    r"""Incident signal and background photon rates per SPAD for one scan position.

    Parameters
    ----------
    response : OpticalResponse
        Weighted delay samples (SPAD, round-trip delay [s], energy fraction of the
        transmitted pulse [-]) and the ambient coupling per SPAD [m^2].
    laser : LaserParams
        Photons per pulse, pulse shape, period.
    ambient : AmbientParams
        In-band ambient irradiance on the scene [W/m^2].
    band_filter : FilterParams
        Receiver band-pass filter. Its transmission is already inside the
        response (the tracer applies every receive-path efficiency); here it
        sets the ambient photon energy and blocks a laser outside the passband.
    instrument : InstrumentParams, optional
        Stray light and ghost [default: none].
    time_step_s : float, optional
        Fine-grid bin width :math:`\Delta t` [s] [default: 50 ps].

    Returns
    -------
    PhotonFlux
        Row form: ``signal_rate_cps`` (n_rows, n_t), one row per SPAD and cluster
        of delays (``row_spad``, start ``t0_s`` per row; module docstring), and
        ``background_rate_cps`` (n_spad,) [photons/s]. ``flux.dense()`` gives the
        same rates on one grid per SPAD.

    Notes
    -----
    With :math:`N = E_p \lambda / (h c)` photons per pulse and samples
    :math:`(s_k, d_k, w_k)`, the rate in bin :math:`i` of SPAD :math:`s` is

    .. math:: R_{s,i} = \frac{N}{\Delta t} \sum_{k: s_k = s} w_k\, P_i(d_k),
              \qquad P_i(d) = \int_{t_i}^{t_{i+1}} p(t - d)\, dt

    with :math:`p` the normalised pulse shape (:mod:`optics.pulse`). It is
    evaluated as (samples binned by delay) * (pulse bin integrals): each
    sample is split linearly between the two grid nodes around :math:`d_k`,
    which keeps its energy and its mean arrival time exactly and widens the
    pulse variance by at most :math:`\Delta t^2 / 4`; the binned samples are
    then convolved with :func:`pulse_kernel`. Hence
    :math:`\sum_i R_{s,i} \Delta t = N \sum_k w_k` exactly up to float error.
    The sum over :math:`k` runs over the samples of one row (a cluster of
    delays on SPAD :math:`s`); :math:`R_{s,i}` is the sum of the SPAD's rows,
    and by linearity nothing depends on how the samples are split into rows.
    The convolution is direct (one kernel per occupied node): each row holds
    a few occupied nodes, so this costs about (occupied nodes) x (kernel bins).

    Before that, the instrument adds (i) stray light: a sample of
    :math:`r_j / M^2` at delay :math:`\delta_j` on every SPAD
    (:func:`instrument_samples`); (ii) a ghost: every sample, stray light
    included, repeated at delay :math:`d_k + \delta_g` with weight
    :math:`g\, w_k` (added energy, one order only: the ghost of a ghost,
    :math:`g^2`, is neglected); (iii) ``instrument.time_offset_s`` added to every
    delay. Delays are then reduced modulo the period.

    The background is :func:`background_rate_cps` times ``instrument.background_scale``.
    """
    for name, value, cls in (
        ("laser", laser, LaserParams),
        ("ambient", ambient, AmbientParams),
        ("band_filter", band_filter, FilterParams),
    ):
        if not isinstance(value, cls):
            raise TypeError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")
    if instrument is None:
        instrument = InstrumentParams()
    elif not isinstance(instrument, InstrumentParams):
        raise TypeError(f"instrument must be an InstrumentParams, got {type(instrument).__name__}")
    check_range("numerics.time_step_s", time_step_s, 0.0, laser.period_s, low_open=True)
    layout = response.layout
    spad, delay_s, fraction = _check_response(response)

    photons = laser.photons_per_pulse
    if not band_filter.passes(laser.wavelength_m):
        warnings.warn(
            f"laser.wavelength_m = {laser.wavelength_m:g} lies outside the filter passband "
            f"({band_filter.center_m:g} +- {0.5 * band_filter.bandwidth_m:g} m): no signal",
            stacklevel=2,
        )
        photons = 0.0

    # Instrument non-idealities as extra samples (stray light, then its ghost too).
    s_spad, s_delay, s_frac = instrument_samples(layout, instrument)
    spad = np.concatenate([spad, s_spad])
    delay_s = np.concatenate([delay_s, s_delay])
    fraction = np.concatenate([fraction, s_frac])
    if instrument.ghost_fraction > 0.0:
        spad = np.concatenate([spad, spad])
        delay_s = np.concatenate([delay_s, delay_s + instrument.ghost_delay_s])
        fraction = np.concatenate([fraction, fraction * instrument.ghost_fraction])
    if instrument.time_offset_s != 0.0:  # skipped at 0: the default stays bit-identical
        delay_s = delay_s + instrument.time_offset_s
    keep = fraction > 0.0
    spad, delay_s, fraction = spad[keep], np.mod(delay_s[keep], laser.period_s), fraction[keep]

    dt = float(time_step_s)
    j_lo, kernel = pulse_kernel(laser, dt)
    x = delay_s / dt
    node = np.floor(x).astype(np.int64)
    spad64 = spad.astype(np.int64)
    macro_of_spad = np.asarray(layout.macro_of_spad, dtype=np.int64)
    order = _sample_order(spad64, node, macro_of_spad)
    cid, c_lo, c_hi, row, row_spad, row_cluster = _rows(
        spad64, node, macro_of_spad, order, kernel.size, kernel.size
    )
    node, x, fraction = node[order], x[order], fraction[order]
    # rows grouped by SPAD, each SPAD's clusters in time order
    by_spad = np.lexsort((row_cluster, row_spad))
    rank = np.empty_like(by_spad)
    rank[by_spad] = np.arange(by_spad.size)
    row, row_spad, row_cluster = rank[row], row_spad[by_spad], row_cluster[by_spad]
    row_nodes = (c_hi - c_lo + 2)[row_cluster]  # node m + 1 of the last sample stays in
    n_t = int(row_nodes.max()) + kernel.size - 1 if row_spad.size else 0
    rate = _deposit_convolve(
        row,
        node - c_lo[cid],
        x - node,  # linear deposit: weight (1 - a) on node m, a on node m + 1
        fraction * (photons / dt),
        row_nodes.astype(np.int64),
        kernel,
        n_t,
    )

    return PhotonFlux(
        layout=layout,
        t0_s=(c_lo[row_cluster] + j_lo) * dt,
        dt_s=dt,
        signal_rate_cps=rate,
        background_rate_cps=_scaled(
            background_rate_cps(response.background_coupling_m2, ambient, band_filter),
            instrument.background_scale,
        ),
        period_s=laser.period_s,
        row_spad=row_spad,
    )
