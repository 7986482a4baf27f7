"""Depth extraction: Histogram -> DepthEstimate (range, intensity, validity, SNR per macro-pixel).

Three estimators behind one registry, :data:`DEPTH_METHODS` (``tdc.depth_method``):

- ``cmm``: centre of mass around the background-subtracted peak, as the paper
  does in MATLAB (Patanwala et al., section III);
- ``coates``: the Coates pile-up correction of first-event histograms, then CMM;
- ``ml``: matched filter / Poisson maximum likelihood of the delay with a
  Gaussian pulse template (the exact first-photon likelihood for first-event
  histograms).

All three share the peak search, the background estimate and the validity
test (module notes in :func:`cmm`). Every architecture's own time offset (the
SST level histogram's centroid sits half a pulse width late) comes from the
histogram's acceptance (:class:`tdc.histogram.Histogram`), so the estimators
need no architecture-specific code. Range = c t / 2.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.special import betainc, ndtr

from spadbase.constants import FWHM_PER_SIGMA
from spadbase.errors import ConfigError, check_range
from tdc import _kernels
from tdc.histogram import Histogram
from tdc.params import C_M_S, DEPTH_METHOD_NAMES, TdcParams

__all__ = [
    "DEPTH_METHODS",
    "DepthEstimate",
    "DepthParams",
    "cmm",
    "coates_cmm",
    "coates_correction",
    "estimate_depth",
    "get_depth_method",
    "matched_filter_ml",
]


@dataclass(frozen=True, kw_only=True)
class DepthParams:
    """Depth-extraction settings (the ``tdc.depth_*`` keys).

    Attributes
    ----------
    method : {"cmm", "ml", "coates"}
        Estimator in :data:`DEPTH_METHODS`.
    window_s : float
        CMM window width, added to the architecture's response width [s].
    pulse_fwhm_s : float
        FWHM of the Gaussian pulse template of ``ml`` [s].
    false_alarm : float
        False-alarm probability per macro-pixel histogram [-].
    """

    method: Literal["cmm", "ml", "coates"] = "cmm"
    window_s: float = 8e-9
    pulse_fwhm_s: float = 4e-9
    false_alarm: float = 1e-3

    def __post_init__(self) -> None:
        if self.method not in DEPTH_METHOD_NAMES:
            raise ConfigError(
                f"tdc.depth_method = {self.method!r} is unknown; "
                f"valid methods: {', '.join(DEPTH_METHOD_NAMES)}"
            )
        check_range("tdc.depth_window_s", self.window_s, 0.0, low_open=True)
        check_range("tdc.depth_pulse_fwhm_s", self.pulse_fwhm_s, 0.0, low_open=True)
        check_range(
            "tdc.depth_false_alarm", self.false_alarm, 0.0, 1.0, low_open=True, high_open=True
        )

    @classmethod
    def from_tdc(cls, tdc: TdcParams) -> DepthParams:
        return cls(
            method=tdc.depth_method,
            window_s=tdc.depth_window_s,
            pulse_fwhm_s=tdc.depth_pulse_fwhm_s,
            false_alarm=tdc.depth_false_alarm,
        )


@dataclass(frozen=True, eq=False)
class DepthEstimate:
    """Depth per macro-pixel from one histogram.

    Attributes
    ----------
    range_m : (n_macro,) ndarray
        Range c t / 2; NaN where no net signal was found [m].
    time_s : (n_macro,) ndarray
        Round-trip time of the return, offset-corrected [s].
    intensity : (n_macro,) ndarray
        Net signal avalanches per cycle in the peak (pile-up corrected for
        ``coates`` and for ``ml`` of first-event histograms) [-].
    valid : (n_macro,) ndarray of bool
        The peak passed the significance test at the false-alarm probability.
    snr : (n_macro,) ndarray
        Net signal over its standard deviation (background and signal shot
        noise, in avalanche units) [-].
    method : str
        Estimator name.
    architecture : str
        Architecture of the histogram.
    """

    range_m: np.ndarray
    time_s: np.ndarray
    intensity: np.ndarray
    valid: np.ndarray
    snr: np.ndarray
    method: str
    architecture: str


# ----------------------------------------------------------------------------- Coates
def _armed(counts: np.ndarray, n_cycles: int) -> np.ndarray:
    """Cycles still armed at each bin, N_k = N - sum_{j<k} c_j."""
    return n_cycles - (np.cumsum(counts, axis=-1) - counts)


def coates_correction(counts: np.ndarray, n_cycles: int) -> np.ndarray:
    r"""Pile-up-corrected first-event histogram (Coates 1968).

    Parameters
    ----------
    counts : (..., n_bins) array_like
        First-event histogram, at most one count per cycle [-].
    n_cycles : int
        Cycles accumulated N [-].

    Returns
    -------
    (..., n_bins) ndarray
        :math:`N \hat\lambda_k`: expected edges per bin over N cycles had the
        converter never been busy [-].

    Notes
    -----
    Of the :math:`N_k = N - \sum_{j<k} c_j` cycles still armed at bin :math:`k`,
    a fraction :math:`1 - e^{-\lambda_k}` registers there, so

    .. math:: \hat\lambda_k = -\ln\!\left(1 - \frac{c_k}{N_k}\right).

    Clamps: where :math:`c_k = N_k > 0` we use :math:`c_k/N_k = 1 - 1/(2N_k)`
    (the estimate is infinite otherwise); where :math:`N_k = 0` nothing is
    known and :math:`\hat\lambda_k = 0`.

    References
    ----------
    .. [1] P. B. Coates, J. Phys. E 1, 878 (1968), doi:10.1088/0022-3735/1/8/437.
    """
    c = np.asarray(counts, dtype=np.float64)
    armed = _armed(c, n_cycles)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(armed > 0, c / np.maximum(armed, 1.0), 0.0)
        frac = np.minimum(frac, 1.0 - 0.5 / np.maximum(armed, 1.0))
    return -n_cycles * np.log1p(-frac)


# ----------------------------------------------------------------------------- shared stages
def _window_bins(hist: Histogram, params: DepthParams) -> int:
    """CMM window in bins: the pulse window plus the architecture's response width."""
    extra = max(hist.accept_width_s - hist.bin_s, 0.0)
    n_w = int(round((params.window_s + extra) / hist.bin_s))
    return max(1, min(n_w, hist.n_bins))


@dataclass(frozen=True, eq=False)
class _Peak:
    j0: np.ndarray  # first bin of the peak window
    n_w: int
    bg: np.ndarray  # background per bin, in units of ``values``
    net: np.ndarray  # net signal in the (final) window, in units of ``values``
    centroid_s: np.ndarray  # CMM centroid in bin-centre coordinates (NaN if net <= 0)
    valid: np.ndarray
    snr: np.ndarray


_CMM_ITERATIONS = 6


def _find_peak(
    hist: Histogram,
    values: np.ndarray,
    eff: np.ndarray | None,
    params: DepthParams,
    eff_div: float = 1.0,
) -> _Peak:
    """Peak search, flank background, iterated CMM centroid and significance, per macro-pixel.

    ``values`` is the histogram the centroid is taken on (the raw int64 counts, or
    float64), ``eff`` the same histogram in Poisson-equivalent avalanche counts
    (for the test), or None for ``values / eff_div``. The per-row work is one
    numba pass per macro-pixel (:func:`tdc._kernels.peak_rows`, identical to the
    array form it replaced); the test statistics below are (n_macro,) arrays.
    """
    n = values.shape[1]
    n_w = _window_bins(hist, params)
    cs = None  # integer counts: exact running sums, no scratch row
    if values.dtype != np.int64:
        values = np.ascontiguousarray(values, dtype=np.float64)
        cs = np.empty(n + 1)  # the float counts' prefix sums
    else:
        values = np.ascontiguousarray(values)
    eff_arr = None if eff is None else np.ascontiguousarray(eff, dtype=np.float64)
    j0, n_f, bg, net, centroid, w_e, f_e = _kernels.peak_rows(
        values,
        cs,
        eff_arr,
        float(eff_div),
        n_w,
        float(hist.bin_s),
        _CMM_ITERATIONS,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        # significance in Poisson-equivalent avalanche counts: conditional binomial test
        pi = n_w / (n_w + n_f)
        total = w_e + f_e
        p = np.where(
            (w_e > 0) & (n_f > 0),
            betainc(np.maximum(w_e, 1e-300), np.maximum(total - w_e + 1.0, 1e-300), pi),
            1.0,
        )
        n_trials = n - n_w + 1
        # the centroid window must fit in the histogram: the kernel pins a centroid that
        # would reach past an end to half a window from it (a target nearer than half of
        # tdc.depth_window_s read as that half window), a depth the method cannot give
        half = 0.5 * n_w * hist.bin_s
        inside = (centroid > half) & (centroid < n * hist.bin_s - half)
        valid = (n_f > 0) & (net > 0) & inside & (p * n_trials < params.false_alarm)
        ratio = n_w / np.maximum(n_f, 1)
        s_e = w_e - ratio * f_e
        var = w_e + ratio**2 * f_e
        snr = np.where(var > 0, s_e / np.sqrt(np.where(var > 0, var, 1.0)), 0.0)
    return _Peak(j0=j0, n_w=n_w, bg=bg, net=net, centroid_s=centroid, valid=valid, snr=snr)


def _result(
    hist: Histogram,
    time_s: np.ndarray,
    intensity: np.ndarray,
    peak: _Peak,
    method: str,
) -> DepthEstimate:
    return DepthEstimate(
        range_m=C_M_S * time_s / 2.0,
        time_s=time_s,
        intensity=intensity,
        valid=peak.valid,
        snr=peak.snr,
        method=method,
        architecture=hist.architecture,
    )


# ----------------------------------------------------------------------------- estimators
def cmm(hist: Histogram, params: DepthParams) -> DepthEstimate:
    r"""Centre-of-mass depth around the background-subtracted peak (the paper's CMM).

    Parameters
    ----------
    hist : Histogram
        Any architecture's histogram.
    params : DepthParams
        Window, false-alarm probability.

    Returns
    -------
    DepthEstimate

    Notes
    -----
    *Window.* :math:`n_w` bins, the pulse window ``window_s`` plus the
    architecture's response beyond one bin (the SPAD pulse width of an SST
    level histogram). The window is put where its sum is largest (a boxcar
    matched filter, on the raw counts: a first-photon histogram under pile-up
    peaks early, as on the instrument).

    *Background.* The mean of the two flanks of :math:`n_w` bins each beside
    the window (clipped at the histogram ends), :math:`\hat b = F / n_f`; local
    flanks follow the slope of a piled-up first-photon histogram.

    *Centroid.* Iterated: a window of :math:`n_w` bins is centred on the
    current estimate (edge bins weighted by their overlap :math:`w_k`) and

    .. math:: \hat t \leftarrow \frac{\sum_k w_k (c_k - \hat b)\, t_k}
                                      {\sum_k w_k (c_k - \hat b)},

    six times from the centre of the peak window (a window the integer search
    left off-centre cuts one tail of the pulse more than the other and biases
    a one-pass CMM by up to ~0.1 bin). Then :math:`\hat t \leftarrow \hat t -
    t_{off}`, with :math:`t_k` the bin centres and :math:`t_{off}` the
    histogram's :attr:`~tdc.histogram.Histogram.offset_s` (0 for a TDC, half
    the pulse width for the SST level histogram). Range :math:`= c \hat t / 2`.

    *Validity.* In avalanche units (counts divided by the counts one avalanche
    adds, :math:`L/b`, which makes the compound-Poisson SST level sum
    Poisson-like), with :math:`W` the sum of the peak window and :math:`F` of
    its flanks: under the null hypothesis (flat Poisson background) and given
    :math:`T = W + F`, :math:`W` is binomial with :math:`\pi = n_w/(n_w + n_f)`,
    so the exact conditional p-value is :math:`p = P(X \ge W) =
    I_\pi(W, T - W + 1)` (regularized incomplete beta; it needs no background
    estimate and holds at low counts). Valid when :math:`p\,(n - n_w + 1) <
    P_{FA}`, the factor being a union bound over every window position
    searched, so the false-alarm probability per histogram is at most
    :math:`P_{FA}` (``tdc.depth_false_alarm``, default 1e-3). A centroid whose
    window would reach past either end of the histogram (a target nearer than
    half the window, or beyond the window's end) is pinned there by the
    iteration and is never valid. SNR
    :math:`= S / \sqrt{W + (n_w/n_f)^2 F}` with :math:`S = W - (n_w/n_f) F`
    (Gaussian, background and signal shot noise).
    """
    counts = np.asarray(hist.counts)
    values = counts if counts.dtype == np.int64 else counts.astype(np.float64)
    peak = _find_peak(hist, values, None, params, eff_div=hist.counts_per_event)
    time = peak.centroid_s - hist.offset_s
    intensity = peak.net / hist.counts_per_event / hist.n_cycles
    return _result(hist, time, intensity, peak, "cmm")


def coates_cmm(hist: Histogram, params: DepthParams) -> DepthEstimate:
    r"""CMM on the Coates-corrected histogram (first-event histograms only).

    Parameters
    ----------
    hist : Histogram
        Histogram; corrected only when ``max_per_cycle == 1`` (``first_photon``,
        ``coincidence`` with one conversion per cycle), otherwise plain CMM.
    params : DepthParams

    Returns
    -------
    DepthEstimate

    Notes
    -----
    The corrected histogram :math:`N\hat\lambda_k` (:func:`coates_correction`)
    goes through :func:`cmm`. Its bins are not Poisson: the variance of
    :math:`N\hat\lambda_k` is about :math:`N\hat\lambda_k \cdot N/N_k`, so the
    validity test uses the Poisson-equivalent counts :math:`N_k \hat\lambda_k`.
    """
    if hist.max_per_cycle != 1:
        return dataclasses.replace(cmm(hist, params), method="coates")
    n = hist.n_cycles
    values = coates_correction(hist.counts, n)
    eff = values * _armed(np.asarray(hist.counts, dtype=np.float64), n) / n
    peak = _find_peak(hist, values, eff, params)
    time = peak.centroid_s - hist.offset_s
    return _result(hist, time, peak.net / n, peak, "coates")


def matched_filter_ml(hist: Histogram, params: DepthParams) -> DepthEstimate:
    r"""Matched-filter / Poisson maximum-likelihood delay with a Gaussian pulse template.

    Parameters
    ----------
    hist : Histogram
        Any architecture's histogram.
    params : DepthParams
        ``pulse_fwhm_s`` gives the template; window and false-alarm as in :func:`cmm`.

    Returns
    -------
    DepthEstimate

    Notes
    -----
    The expected counts of bin :math:`k` for a return at :math:`\tau` are
    :math:`\lambda_k = B + A\,g_k(\tau)` with the template

    .. math:: g_k(\tau) = \Phi\!\left(\frac{t_k + a + L - \tau}{\sigma}\right)
                        - \Phi\!\left(\frac{t_k + a - \tau}{\sigma}\right),

    the probability that a Gaussian arrival (:math:`\sigma` = FWHM / 2.355)
    falls in the bin's acceptance :math:`[t_k + a, t_k + a + L)` (so the SST
    offset is part of the model). The fit covers the peak window and its
    flanks; for each :math:`\tau` on a grid (steps of one bin over
    :math:`\pm\max(8, n_w/4)` bins around the CMM estimate, then :math:`b/8`
    around the best point), :math:`A \ge 0` and :math:`B > 0` maximise the
    likelihood (two-parameter Newton), and :math:`\hat\tau` is the parabolic
    vertex of the profile likelihood.

    Poisson likelihood :math:`\sum_k c_k \ln\lambda_k - \lambda_k` in general
    (for the correlated SST level sum it is a quasi-likelihood: the estimating
    equations stay unbiased). First-event histograms (``max_per_cycle == 1``)
    use the exact first-photon likelihood, per cycle rates
    :math:`\mu_k = (B + A g_k)` and :math:`N_k` armed cycles,

    .. math:: \ell = \sum_k c_k \ln\!\left(1 - e^{-\mu_k}\right) - (N_k - c_k)\,\mu_k,

    which removes the pile-up bias the way the Coates correction does.
    Validity and SNR are those of :func:`cmm` (``coates`` variant for
    first-event histograms).
    """
    n = hist.n_cycles
    counts = np.asarray(hist.counts, dtype=np.float64)
    first_event = hist.max_per_cycle == 1
    if first_event:
        values = coates_correction(counts, n)
        eff = values * _armed(counts, n) / n
        peak = _find_peak(hist, values, eff, params)
    else:
        raw = np.asarray(hist.counts)
        values = raw if raw.dtype == np.int64 else counts
        peak = _find_peak(hist, values, None, params, eff_div=hist.counts_per_event)
    sigma = params.pulse_fwhm_s / FWHM_PER_SIGMA
    b = hist.bin_s
    a, width = hist.accept_start_s, hist.accept_width_s
    centres = hist.bin_centres_s
    armed_all = _armed(counts, n)
    n_w = peak.n_w
    time = np.full(hist.n_macro, np.nan)
    intensity = np.zeros(hist.n_macro)
    half_search = max(8, n_w // 4)
    for m in range(hist.n_macro):
        if not peak.net[m] > 0:
            continue
        j0 = int(peak.j0[m])
        lo, hi = max(j0 - n_w, 0), min(j0 + 2 * n_w, hist.n_bins)
        c, tk = counts[m, lo:hi], centres[lo:hi]
        if first_event:
            rest = np.maximum(armed_all[m, lo:hi] - c, 0.0)
            terms, net, bg, floor = (
                _first_photon_terms(c, rest),
                peak.net[m] / n,
                peak.bg[m] / n,
                1e-9,
            )
        else:
            terms, net, bg, floor = _poisson_terms(c), peak.net[m], peak.bg[m], 1e-6

        # coarse grid of one bin around the CMM estimate, then b/8 around the best point
        coarse = peak.centroid_s[m] - hist.offset_s + np.arange(-half_search, half_search + 1) * b
        ell, _ = _profile(coarse, tk + a, width, sigma, terms, net, bg, floor)
        fine = coarse[int(np.argmax(ell))] + np.arange(-8, 9) * (b / 8.0)
        ell, amp = _profile(fine, tk + a, width, sigma, terms, net, bg, floor)
        i = int(np.argmax(ell))
        shift = 0.0
        if 0 < i < len(fine) - 1:
            den = ell[i - 1] - 2.0 * ell[i] + ell[i + 1]
            if den < 0:
                shift = 0.5 * (ell[i - 1] - ell[i + 1]) / den
        time[m] = fine[i] + shift * (b / 8.0)
        intensity[m] = amp[i] if first_event else amp[i] / n
    return _result(hist, time, intensity, peak, "ml")


Terms = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _profile(
    taus: np.ndarray,
    lo_s: np.ndarray,
    width: float,
    sigma: float,
    terms: Terms,
    net: float,
    bg: float,
    floor: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Profile likelihood over a grid of delays: template rows, then the amplitude fit."""
    g = ndtr((lo_s + width - taus[:, None]) / sigma) - ndtr((lo_s - taus[:, None]) / sigma)
    return _fit_amplitude(terms, g, net, bg, floor)


def _poisson_terms(c: np.ndarray) -> Terms:
    """Per-bin log-likelihood and its first two derivatives in the bin mean, Poisson."""

    def terms(lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return c * np.log(lam) - lam, c / lam - 1.0, -c / (lam * lam)

    return terms


def _first_photon_terms(c: np.ndarray, rest: np.ndarray) -> Terms:
    """The same for the first-photon (binomial hazard) likelihood, ``rest = N_k - c_k``."""

    def terms(mu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mu = np.minimum(mu, 50.0)  # e^-50: the bin is certain to fire; avoids overflow
        em1 = np.expm1(mu)
        ell = c * np.log(-np.expm1(-mu)) - rest * mu
        return ell, c / em1 - rest, -c * (em1 + 1.0) / (em1 * em1)

    return terms


def _fit_amplitude(
    terms: Terms, g: np.ndarray, net: float, bg: float, floor: float, iters: int = 15
) -> tuple[np.ndarray, np.ndarray]:
    """Maximise sum_k ell_k(B + A g_k) over A >= 0, B >= floor for every row of ``g``.

    Returns the maximised log-likelihood and A per row (two-parameter Newton,
    falling back to a one-parameter step where the Hessian is not negative definite).
    """
    gsum = g.sum(axis=1)
    amp = np.maximum(net, 1e-3) / np.maximum(gsum, 1e-12)
    bgr = np.full(g.shape[0], max(bg, floor))
    for _ in range(iters):
        lam = bgr[:, None] + amp[:, None] * g
        _, d1, d2 = terms(lam)
        ga, gb = (g * d1).sum(axis=1), d1.sum(axis=1)
        haa, hab, hbb = (g * g * d2).sum(axis=1), (g * d2).sum(axis=1), d2.sum(axis=1)
        det = haa * hbb - hab * hab
        ok = (haa < 0) & (det > 0)
        safe = np.where(ok, det, 1.0)
        da = np.where(
            ok,
            (hbb * ga - hab * gb) / safe,
            np.where(haa < 0, ga / np.where(haa < 0, haa, -1.0), 0.0),
        )
        db = np.where(ok, (haa * gb - hab * ga) / safe, 0.0)
        amp = np.maximum(amp - da, 0.0)
        bgr = np.maximum(bgr - db, floor)
    ell = terms(bgr[:, None] + amp[:, None] * g)[0].sum(axis=1)
    return ell, amp


# ----------------------------------------------------------------------------- registry
DepthMethod = Callable[[Histogram, DepthParams], DepthEstimate]

DEPTH_METHODS: dict[str, DepthMethod] = {
    "cmm": cmm,
    "ml": matched_filter_ml,
    "coates": coates_cmm,
}
"""Depth method name -> ``(histogram, DepthParams) -> DepthEstimate``."""


def get_depth_method(name: str) -> DepthMethod:
    """The depth estimator called ``name``; ConfigError listing the valid names."""
    if name not in DEPTH_METHODS:
        raise ConfigError(
            f"tdc.depth_method = {name!r} is unknown; valid methods: {', '.join(DEPTH_METHODS)}"
        )
    return DEPTH_METHODS[name]


def estimate_depth(hist: Histogram, params: DepthParams | TdcParams) -> DepthEstimate:
    """Depth of every macro-pixel with the configured method (``params.method``)."""
    p = params if isinstance(params, DepthParams) else DepthParams.from_tdc(params)
    return get_depth_method(p.method)(hist, p)
