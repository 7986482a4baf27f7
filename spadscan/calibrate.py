r"""Calibration against measured histograms (issue 12): baseline, candidates, selection, gain.

The forward model of a run is the noise-free expected histogram of
:mod:`expected` on the run's own bins, from the run's config
(:meth:`spadscan.measurement.Measurement.run_config`) and one traced optical
response per geometry (:func:`spadscan.histogram.trace_plane_response`).
Three nuisances are fitted jointly over all runs, always (docs/calibration.md):

- ``s_sig``: every laser sample's rate (target return, stray light, ghost) times
  ``s_sig`` *before* the dead-time model (pile-up makes the histogram
  non-linear in it);
- ``s_bg``: the incident ambient rate of every SPAD times ``s_bg`` (the dark
  count rate is not scaled);
- ``t_off``: every laser sample delayed by ``t_off`` (the flux is folded into
  the period by :mod:`expected.rates`, so a shift wraps as the hardware does).

None of them re-traces: the response is traced once per geometry and the
flux of a run is cached per value of the keys that change it.

Statistic: the deviance :math:`D = 2 \sum_k [n_k \ln(n_k/\mu_k) - (n_k - \mu_k)]`
(``-2 ln`` of the likelihood ratio to the saturated model). For the
one-conversion-per-cycle architectures (``first_photon``, ``coincidence`` with
one conversion) a last cell holds the cycles without conversion, which makes
it the multinomial deviance (Coates 1968); ``multi_event`` is Poisson.
``sst`` level sums are not counts: there the statistic is the Gaussian
:math:`\sum_k (n_k - \mu_k)^2 / V_k` with the model's per-bin variance
(``expected.architectures.sst_moments``); the goodness of fit uses the SST chain
covariance of ``expected.noise`` (docs/expected.md: null p-values uniform).
Fits: iminuit's Migrad, parameter errors from Hesse (``errordef = 1``: the
statistic is ``-2 ln L`` up to a constant).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import stats

from spadbase.constants import C_M_S
from spadbase.errors import ConfigError
from tdc._timing import skew_dnl

if TYPE_CHECKING:
    from raycast.response import OpticalResponse
    from spadscan.config import Config
    from spadscan.measurement import Measurement, Run

__all__ = [
    "CANDIDATES",
    "NUISANCES",
    "CalibrationResult",
    "Fit",
    "RunModel",
    "build_models",
    "calibrate",
    "deviance",
    "effect_limits",
    "effect_overrides",
    "fit",
    "predict",
]

NUISANCES = ("s_sig", "s_bg", "t_off")
"""The nuisances fitted jointly over all runs, always."""

SST_MIN_VARIANCE = 25.0
"""Adjacent differenced SST bins are summed until their variance reaches this in the fit,
as in the goodness of fit (``expected.noise.chi2_test``): the Gaussian limit."""

SST_CROSSTALK_ITERATIONS = 3
"""Crosstalk cascade generations of an ``sst`` run's chain solution
(``expected.macro_pixel.solve_macro_pixel``'s ``crosstalk_iterations``; the other
architectures keep its first order, 1). The SST's level counts resolve the cascades: on
``--plan sst``'s white 2 m run (Table II crosstalk) the first order moved the fitted time
offset by -0.51 of its error against the second generation and -0.56 against the third
(Asimov; the fourth adds ~0.004); on 180 Monte-Carlo replicas -0.50 +- 0.07 with the
first order, +0.06 +- 0.07 with three (docs/calibration.md, SST timing)."""

TRACE_SCALE = "eps_trace."
"""Prefix of the per-geometry trace scales ``eps_trace.{g}`` (:func:`trace_priors`)."""

_NUISANCE_START = {"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0}
_NUISANCE_LIMITS: dict[str, tuple[float | None, float | None]] = {
    "s_sig": (0.05, 20.0),
    "s_bg": (0.0, 50.0),
    "t_off": (-5e-9, 5e-9),
}


@dataclass(frozen=True)
class Candidate:
    """One effect of the catalogue: its free parameters, limits and starting values.

    Attributes
    ----------
    name : str
        The catalogue name (issue 12).
    params : tuple of str
        Free parameters, in fit units (seconds, fractions, photons).
    limits : dict
        name -> (low, high).
    start : dict
        name -> starting value (refined from the residuals where they point at one).
    """

    name: str
    params: tuple[str, ...]
    limits: dict[str, tuple[float, float]]
    start: dict[str, float]


_N_PHASES = 16


def _skew_names() -> tuple[str, ...]:
    # 15 free offsets; the 16th is minus their sum (mean zero, as the catalogue says)
    return tuple(f"offset_{p}_s" for p in range(_N_PHASES - 1))


CANDIDATES: dict[str, Candidate] = {
    "afterpulsing": Candidate(
        "afterpulsing",
        ("prob", "tau_s"),
        {"prob": (0.0, 0.3), "tau_s": (2e-9, 2e-6)},
        {"prob": 0.02, "tau_s": 100e-9},
    ),
    "timing_tail": Candidate(
        "timing_tail",
        ("fraction", "tau_s"),
        {"fraction": (0.0, 0.95), "tau_s": (0.05e-9, 20e-9)},
        {"fraction": 0.15, "tau_s": 1e-9},
    ),
    "stray_light": Candidate(
        "stray_light",
        ("delay_s", "photons_per_cycle"),
        {"delay_s": (0.0, 30e-9), "photons_per_cycle": (0.0, 5.0)},
        {"delay_s": 5e-9, "photons_per_cycle": 0.05},
    ),
    "ghost": Candidate(
        "ghost",
        ("delay_s", "ratio"),
        {"delay_s": (0.2e-9, 15e-9), "ratio": (0.0, 2.0)},
        {"delay_s": 3e-9, "ratio": 0.2},
    ),
    "tdc_phase_skew": Candidate(
        "tdc_phase_skew",
        _skew_names(),
        # placeholder: half the presets' 4 ns clock period; a fit sizes them from the
        # runs' bin and phases (effect_limits)
        {n: (-2e-9, 2e-9) for n in _skew_names()},
        dict.fromkeys(_skew_names(), 0.0),
    ),
    "dead_time_model": Candidate(
        "dead_time_model",
        ("dead_time_s",),
        {"dead_time_s": (1e-9, 60e-9)},
        {"dead_time_s": 10e-9},
    ),
}
"""The catalogue of issue 12, with the fit's parameterisation of each effect."""

DEAD_TIME_MODELS = ("nonparalyzable", "paralyzable", "passive")


def effect_limits(name: str, models: Sequence[RunModel]) -> dict[str, tuple[float, float]]:
    """The fit limits of an effect's parameters on ``models``.

    ``tdc_phase_skew``: every offset within half a clock period, +-P b / 2 of the runs'
    (smallest) ``tdc.sst_phases * tdc.bin_s``, less 1e-6 of it (open interval): the
    domain of ``tdc.sst_skew_s``. Beyond +-b/2 the SST's samples change order (each
    still at its own instant, in its own bin) and the converters' edges are taken
    sorted (``tdc._timing.skew_dnl``). The 16th offset, minus the sum of the 15 free
    ones, is bounded by the key itself (docs/calibration.md, Phase skew range).
    Other effects: ``CANDIDATES``.
    """
    cand = CANDIDATES[name]
    if name == "tdc_phase_skew" and models:
        clock = min(float(m.config.tdc.sst_phases) * float(m.config.tdc.bin_s) for m in models)
        half = 0.5 * clock * (1.0 - 1e-6)
        return dict.fromkeys(cand.params, (-half, half))
    return dict(cand.limits)


# ----------------------------------------------------------------------------- effect -> config
def _phase_offsets(values: Mapping[str, float]) -> tuple[float, ...]:
    free = [float(values[n]) for n in _skew_names()]
    return (*free, -sum(free))


def effect_overrides(
    name: str, values: Mapping[str, Any], config: Config, s_sig: float = 1.0
) -> dict[str, dict[str, Any]]:
    r"""The config keys of one catalogue effect at ``values`` (docs/measurement.md's table).

    Parameters
    ----------
    name : str
        Catalogue effect.
    values : mapping
        Its fit parameters (``model`` for ``dead_time_model``).
    config : Config
        The believed config (laser photons, PDP x FF, existing stray reflections).
    s_sig : float
        Signal-efficiency scale: a stray light of ``photons_per_cycle`` detected
        photons at scale ``s_sig`` is the energy ratio
        :math:`r = \mu / (\eta N s_{sig})` of the believed laser.

    Returns
    -------
    dict
        section -> key -> value.
    """
    v = values
    if name == "afterpulsing":
        return {
            "spad": {
                "afterpulse_prob": float(v["prob"]),
                "afterpulse_tau_s": float(v["tau_s"]),
                "afterpulse_weights": 1.0,
            }
        }
    if name == "timing_tail":
        return {
            "laser": {
                "pulse_shape": "gaussian_exp_tail",
                "tail_fraction": float(v["fraction"]),
                "tail_tau_s": float(v["tau_s"]),
            }
        }
    if name == "stray_light":
        eta_n = config.spad.detection_efficiency * config.laser.photons_per_pulse * s_sig
        inst = config.instrument
        return {
            "instrument": {
                "stray_delays_s": [*inst.stray_delays_s, float(v["delay_s"])],
                "stray_power_ratios": [
                    *inst.stray_power_ratios,
                    float(v["photons_per_cycle"]) / eta_n,
                ],
            }
        }
    if name == "ghost":
        return {
            "instrument": {
                "ghost_delay_s": float(v["delay_s"]),
                "ghost_fraction": float(v["ratio"]),
            }
        }
    if name == "tdc_phase_skew":
        off = tuple(v["offsets_s"]) if "offsets_s" in v else _phase_offsets(v)
        # the converters' bins between the edges, sorted if they reorder (skew_dnl)
        dnl = skew_dnl(float(config.tdc.bin_s), off)
        return {"tdc": {"sst_skew_s": list(off), "dnl_lsb": dnl}}
    if name == "dead_time_model":
        return {
            "spad": {"dead_time_model": str(v["model"]), "dead_time_s": float(v["dead_time_s"])}
        }
    raise ConfigError(f"unknown effect {name!r}; valid: {', '.join(CANDIDATES)}")


def _apply(config: Config, overrides: Mapping[str, Mapping[str, Any]]) -> Config:
    for section, changes in overrides.items():
        current = config.params[section]
        conv: dict[str, Any] = {}
        for key, value in changes.items():
            old = getattr(current, key)
            # keep the section's own container types (tuples in the frozen params)
            conv[key] = (
                tuple(value) if isinstance(old, tuple) and isinstance(value, list) else value
            )
            if isinstance(old, tuple) and not isinstance(value, (list, tuple)):
                conv[key] = (value,)
        config = config.replace(section, **conv)
    return config


# ----------------------------------------------------------------------------- the run model
@dataclass
class RunModel:
    """What a run's expected histogram needs and does not fit: config, response, bins.

    Attributes
    ----------
    run : Run
        The measured run.
    config : Config
        Its believed config (``Measurement.run_config``).
    response : OpticalResponse
        Traced once per geometry.
    macro : int
        The macro-pixel of the histogram.
    cache : dict
        Fluxes and macro-pixel solutions per key (bounded).
    trace_key, trace_sigma : str or None, float
        The nuisance key ``eps_trace.{g}`` of the run's traced response (one per
        geometry, shared by the runs of one trace) and the relative standard error of
        its prior (:func:`trace_priors`); None: no trace scale.
    """

    run: Run
    config: Config
    response: OpticalResponse
    macro: int
    cache: dict[Any, Any] = field(default_factory=dict, repr=False)
    sst_whitener: np.ndarray | None = field(default=None, repr=False)
    trace_key: str | None = None
    trace_sigma: float = 0.0
    sst_trace_cov: np.ndarray | None = field(default=None, repr=False)
    sst_merge: np.ndarray | None = field(default=None, repr=False)

    def prepare_sst(
        self,
        nuisance: Mapping[str, float] | None = None,
        effects: Sequence[tuple[str, Mapping[str, Any]]] = (),
        *,
        jitter: bool = True,
    ) -> None:
        r"""The fit's whitening of an ``sst`` run: Cholesky factor :math:`L` of the
        covariance :math:`C = C_{noise} + C_{trace}` of the differenced level histogram at
        the believed config (nuisances 1, 1, 0, no effect), or at ``nuisance`` and
        ``effects`` (:func:`refine_sst`). :math:`C_{noise}`: the
        chain covariance (``expected.noise.sst_difference_covariance``); :math:`C_{trace}`:
        the trace's share error (:meth:`trace_share_covariance`). The fit's residuals are
        then :math:`r = L^{-1} (D n - D \mu)`, :math:`\sum r^2` the generalised
        least-squares statistic at a fixed covariance. The per-bin
        :math:`(n - \mu)/\sqrt{V}` it replaced treated the SST's bins as independent,
        while one pulse covers some 40 samples: a candidate's improvement was then counted
        many times over (a clean SST file named stray light at delta BIC 106;
        docs/calibration.md, SST). A diagonal of ``n_cycles * 1e-12`` is added (the floor
        of the per-bin variance). ``jitter=False``: the chain covariance without the
        jitter's shift of term 1 (``expected._sst_cov``), the covariance of the un-jittered
        outputs, which :func:`refine_sst` falls back to where the jittered one is not
        positive definite.
        """
        from expected.noise import merge_matrix, sst_difference_covariance

        nuisance = dict(_NUISANCE_START) if nuisance is None else dict(nuisance)
        mu0 = self.expected(nuisance, effects)
        sol, tdc = self.cache["last_sol"]
        spad = None
        if not jitter and sol.spad is not None:
            spad = dataclasses.replace(sol.spad, jitter_fwhm_s=0.0, jitter_tail_fraction=0.0)
        cov = sst_difference_covariance(sol, tdc, _grid(self), self.n_cycles, spad=spad)
        self.sst_trace_cov = self.trace_share_covariance(mu0, nuisance, effects)
        self.expected(nuisance, effects)  # last_sol back at the point
        cov = cov + self.sst_trace_cov + np.eye(cov.shape[0]) * (self.n_cycles * 1e-12)
        a = merge_matrix(np.diag(cov), SST_MIN_VARIANCE)
        self.sst_merge = a
        self.sst_whitener = np.linalg.cholesky(a @ cov @ a.T)

    def trace_share_covariance(
        self,
        mu0: np.ndarray,
        nuisance: Mapping[str, float] = _NUISANCE_START,
        effects: Sequence[tuple[str, Mapping[str, Any]]] = (),
        h: float = 0.01,
    ) -> np.ndarray:
        r"""Covariance of the differenced SST histogram from the error of the traced
        shares of the macro-pixel's SPADs, at a fixed total (the total is the trace
        scale's, :func:`trace_priors`).

        A traced SPAD's power ratio :math:`w_i` is a sum of independent ray
        contributions :math:`x_k`, so its Monte-Carlo variance is estimated by
        :math:`d_i = \sum_{k \in i} x_k^2` (the plain estimator's, e.g. Kalos and
        Whitlock, *Monte Carlo Methods*, 2008, sec. 2.6; tested against the scatter of
        re-traced responses). The data's own trace (a synthetic file) adds
        :math:`d_i (\sigma_d / \sigma_m)^2`, its recorded relative error of the total
        over the calibration's (:func:`trace_sigma`). At a fixed total the share errors
        are :math:`\delta w_\perp = P \delta w`, :math:`P = I - f 1^T`,
        :math:`f = w / \sum w`, so with :math:`J_i = \partial (D\mu) / \partial \ln w_i`
        (forward differences of ``h``, the SPAD's traced rows scaled by :math:`1 + h`)

        .. math:: C_{trace} = J\, W^{-1} P\, \mathrm{diag}(d)\, P^T W^{-1} J^T,
                  \qquad W = \mathrm{diag}(w).

        At a bright return the SST level is not linear in the shares (each SPAD's pile-up),
        so their error moves the shape, not only the scale: a clean white 99 % run at 2 m
        (41 photons a cycle, 10 000 cycles) fitted with one trace against data made with
        another gave chi2 252-256 on 98 dof without it (docs/calibration.md, SST p-value).
        Left out: the correlation of two runs that share one trace (block-diagonal per run).
        """
        from expected.macro_pixel import macro_spads

        n_bins = int(mu0.size)
        r = self.response
        spads = np.asarray(macro_spads(r.layout, self.macro), dtype=np.int64)
        w_all = r.power_ratio_per_spad()
        d_all = np.asarray(
            np.bincount(
                r.signal_spad,
                weights=np.asarray(r.signal_fraction) ** 2,
                minlength=r.layout.n_spad,
            ),
            dtype=np.float64,
        )
        w, d = w_all[spads], d_all[spads]
        total = float(w.sum())
        if not total > 0.0:
            return np.zeros((n_bins, n_bins))
        pr, se = total, float(np.sqrt(d.sum()))
        pd, ed = (
            self.run.attrs.get("synth_power_ratio"),
            self.run.attrs.get("synth_power_ratio_std_error"),
        )
        if pd is not None and ed is not None and float(pd) > 0.0 and se > 0.0:
            d = d * (1.0 + ((float(ed) / float(pd)) / (se / pr)) ** 2)
        keep = w > 0.0
        lit, w, d = spads[keep], w[keep], d[keep]
        f = w / total
        proj = np.eye(w.size) - np.outer(f, np.ones(w.size))
        cov_rel = (proj * d) @ proj.T / np.outer(w, w)
        d0 = np.diff(mu0, prepend=0.0)
        jac = np.empty((n_bins, w.size))
        for j, sp in enumerate(lit):
            mu = self._expected_at(nuisance, effects, (int(sp), 1.0 + h))
            jac[:, j] = (np.diff(mu, prepend=0.0) - d0) / h
        return np.asarray(jac @ cov_rel @ jac.T)

    @property
    def counts(self) -> np.ndarray:
        return np.asarray(self.run.histogram, dtype=np.float64)

    @property
    def n_cycles(self) -> int:
        return int(self.run.n_cycles)

    @property
    def one_per_cycle(self) -> bool:
        arch = self.run.architecture
        if arch == "first_photon":
            return True
        return arch == "coincidence" and int(self.config.tdc.coincidence_conversions) == 1

    @property
    def return_s(self) -> float:
        return 2.0 * float(self.run.distance_m or 0.0) / C_M_S

    def trace_scale(self, nuisance: Mapping[str, float]) -> float:
        """The run's trace scale in ``nuisance`` (1 without a trace key or without a value)."""
        if self.trace_key is None:
            return 1.0
        return float(nuisance.get(self.trace_key, 1.0))

    def base_flux(self) -> Any:
        """The run's flux as believed (no effect, no nuisance): made once.

        Only the rows of the SPADs the macro-pixel's solution reads are kept: its own and
        their eight neighbours (the crosstalk halo, ``expected.macro_pixel``). The others
        change no bin of this macro-pixel, and every effect of :meth:`flux` costs in
        proportion to the rows (a timing tail convolves each): a flash sensor of 64 x 64
        SPADs traces all 4096, of which a macro-pixel of 4 x 4 reads at most 36. The kept
        rows keep their order, so the solution is the same (tested).
        """
        import optics

        if "flux" not in self.cache:
            c = self.config
            f = optics.photon_flux(
                self.response,
                c.laser,
                c.ambient,
                c.filter,
                c.instrument,
                time_step_s=c.numerics.time_step_s,
            )
            self.cache["flux"] = _rows_read_by(f, self.macro)
        return self.cache["flux"]

    def flux(
        self,
        nuisance: Mapping[str, float],
        effects: Sequence[tuple[str, Mapping[str, Any]]],
        *,
        spad_factor: tuple[int, float] | None = None,
    ) -> Any:
        r"""The flux with the laser-side effects and the nuisances applied, row by row.

        By linearity of the flux in the delay samples (``optics.photon_flux``), without
        re-convolving: a stray reflection adds one row per SPAD of the pulse kernel at its
        delay, :math:`\mu / (\eta M s_{sig})` photons each (M SPADs of the macro-pixel);
        a ghost repeats every row ``delay_s`` later times ``ratio``; a timing tail
        replaces every row :math:`R` by :math:`(1-f) R + f\, R * \tau^{-1} e^{-t/\tau}`
        (the Gaussian core keeps time zero, as ``gaussian_exp_tail``); then every row
        times ``s_sig``, delayed by ``t_off``, and the ambient times ``s_bg``. The traced
        rows (target return, and so its ghost) are first scaled by the run's trace scale
        ``nuisance[trace_key]`` (default 1; :func:`trace_priors`), the stray light not
        (it is not traced).
        """
        from expected.macro_pixel import macro_spads
        from optics.photon_flux import pulse_kernel

        f = self.base_flux()
        s_sig, s_bg, t_off = (float(nuisance[k]) for k in NUISANCES)
        rates = np.asarray(f.signal_rate_cps, dtype=np.float64) * self.trace_scale(nuisance)
        t0 = np.asarray(f.row_t0_s(), dtype=np.float64)
        rs = np.asarray(f.row_spad_index(), dtype=np.int64)
        if spad_factor is not None:  # one SPAD's traced rows (trace_share_covariance)
            rates = np.where((rs == spad_factor[0])[:, None], rates * spad_factor[1], rates)
        dt = float(f.dt_s)
        laser = self.config.laser
        for name, v in effects:
            if name == "stray_light":
                j_lo, kern = pulse_kernel(laser, dt)
                spads = np.asarray(macro_spads(f.layout, self.macro), dtype=np.int64)
                eta = float(self.config.spad.detection_efficiency)
                per_spad = float(v["photons_per_cycle"]) / (eta * spads.size * s_sig)
                # whole-bin start: the sub-bin part of the delay is a shift of t0 (exact
                # for piecewise-constant rates, as expected.rates integrates them)
                n = max(rates.shape[1], kern.size)
                rates = np.pad(rates, ((0, 0), (0, n - rates.shape[1])))
                row = np.zeros((spads.size, n))
                row[:, : kern.size] = per_spad * kern / dt
                rates = np.vstack([rates, row])
                t0 = np.concatenate([t0, np.full(spads.size, j_lo * dt + float(v["delay_s"]))])
                rs = np.concatenate([rs, spads])
            elif name == "ghost":
                rates = np.vstack([rates, rates * float(v["ratio"])])
                t0 = np.concatenate([t0, t0 + float(v["delay_s"])])
                rs = np.concatenate([rs, rs])
        for name, v in effects:
            if name == "timing_tail":
                frac, tau = float(v["fraction"]), float(v["tau_s"])
                n_ext = (
                    int(math.ceil(tau * math.log(max(frac, 1e-300) / 1e-9) / dt)) if frac > 0 else 0
                )
                n_ext = max(n_ext, 1)
                # exponential delay density integrated over each fine bin
                j = np.arange(n_ext + 1)
                kern = np.exp(-j * dt / tau) - np.exp(-(j + 1) * dt / tau)
                kern[-1] += math.exp(-(n_ext + 1) * dt / tau)  # the rest in the last bin
                padded = np.pad(rates, ((0, 0), (0, n_ext)))
                from scipy.signal import oaconvolve

                tail = oaconvolve(padded, kern[None, :], axes=1)[:, : padded.shape[1]]
                rates = (1.0 - frac) * padded + frac * tail
        return dataclasses.replace(
            f,
            signal_rate_cps=rates * s_sig,
            background_rate_cps=np.asarray(f.background_rate_cps) * s_bg,
            t0_s=np.mod(t0 + t_off, f.period_s),
            row_spad=rs,
        )

    def expected(
        self, nuisance: Mapping[str, float], effects: Sequence[tuple[str, Mapping[str, Any]]] = ()
    ) -> np.ndarray:
        """Expected counts on the run's bins at the nuisances, with ``effects`` applied.

        Parameters
        ----------
        nuisance : mapping
            ``s_sig``, ``s_bg``, ``t_off`` [-, -, s].
        effects : sequence of (name, values)
            Catalogue effects (:func:`effect_overrides`): the laser-side ones on the
            flux (:meth:`flux`), the SPAD and TDC ones as config keys.

        Returns
        -------
        (n_bins,) ndarray
            Expected counts over the run's cycles.
        """
        return self._expected_at(nuisance, effects)

    def _expected_at(
        self,
        nuisance: Mapping[str, float],
        effects: Sequence[tuple[str, Mapping[str, Any]]] = (),
        spad_factor: tuple[int, float] | None = None,
    ) -> np.ndarray:
        """:meth:`expected`, with one SPAD's traced rows times ``spad_factor[1]``
        (:meth:`trace_share_covariance`)."""
        from expected.architectures import EXPECTED_ARCHITECTURES, sst_moments
        from expected.macro_pixel import solve_macro_pixel

        s_sig = float(nuisance["s_sig"])
        spad, tdc = self.config.spad, self.config.tdc
        sol_key: list[Any] = [tuple(float(nuisance[k]) for k in NUISANCES)]
        sol_key.append(self.trace_scale(nuisance))
        sol_key.append(spad_factor)
        for name, values in effects:
            if name in ("afterpulsing", "dead_time_model", "tdc_phase_skew"):
                ov = effect_overrides(name, values, self.config, s_sig)
                if "spad" in ov:
                    spad = dataclasses.replace(spad, **ov["spad"])
                if "tdc" in ov:
                    tdc = dataclasses.replace(tdc, **{k: tuple(x) for k, x in ov["tdc"].items()})
            if name != "tdc_phase_skew":  # the skew moves bins only: the chain is reused
                sol_key.append((name, tuple(sorted((k, repr(x)) for k, x in values.items()))))
        grid = _grid(self)
        sk = ("sol", tuple(sol_key))
        # the histogram of a solution at these TDC values (the phase skew moves bins only):
        # one solution's histogram is asked for many times over (every Jacobian column of a
        # trace scale re-reads the other runs at the same point, the leave-one-out's
        # cross terms), and for ``multi_event`` it costs ~3 x the solution
        # (docs/calibration.md, Speed, s24)
        hk = (
            sk,
            tuple((n, tuple(sorted((k, repr(x)) for k, x in v.items()))) for n, v in effects),
            grid,
            self.run.architecture,
        )
        hist = self.cache.get("hist")
        if sk in self.cache and hist is not None and hk in hist:
            mu, var = hist[hk]
            self.cache["last_sol"] = (self.cache[sk], tdc)
            if var is not None:
                self.cache["sst_var"] = self.n_cycles * np.maximum(var, 1e-12)
            return self.n_cycles * mu
        if sk not in self.cache:
            if len(self.cache) > 48:
                keep = {k: self.cache[k] for k in ("flux",) if k in self.cache}
                self.cache.clear()
                self.cache.update(keep)
            self.cache[sk] = solve_macro_pixel(
                self.flux(nuisance, effects, spad_factor=spad_factor),
                spad,
                self.macro,
                origin_s=grid.t0_s,
                max_step_s=grid.bin_s,
                crosstalk_iterations=(
                    SST_CROSSTALK_ITERATIONS if self.run.architecture == "sst" else 1
                ),
            )
        sol = self.cache[sk]
        self.cache["last_sol"] = (sol, tdc)
        mu = np.asarray(
            EXPECTED_ARCHITECTURES[self.run.architecture](sol, tdc, grid), dtype=np.float64
        )
        var = None
        if self.run.architecture == "sst":
            var = sst_moments(sol, tdc, grid)[1]
            self.cache["sst_var"] = self.n_cycles * np.maximum(var, 1e-12)
        hist = self.cache.setdefault("hist", {})
        if len(hist) > 256:  # a long phase-skew fit: many TDC values on one solution
            hist.clear()
        hist[hk] = (mu, var)  # per cycle: the run's cycles multiply it as they are read
        return self.n_cycles * mu


def _rows_read_by(f: Any, macro: int) -> Any:
    """The flux's rows of macro-pixel ``macro``'s SPADs and their 8 neighbours, in order."""
    from expected.macro_pixel import macro_spads

    lay = f.layout
    spads = np.asarray(macro_spads(lay, macro), dtype=np.int64)
    r, col = np.divmod(spads, int(lay.n_cols))
    near = np.zeros((int(lay.n_rows) + 2, int(lay.n_cols) + 2), dtype=bool)
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            near[r + dr, col + dc] = True
    keep_spad = near[1:-1, 1:-1].reshape(-1)
    rs = np.asarray(f.row_spad_index(), dtype=np.int64)
    keep = np.flatnonzero(keep_spad[rs])
    if keep.size == rs.size:
        return f
    return dataclasses.replace(
        f,
        signal_rate_cps=np.asarray(f.signal_rate_cps)[keep],
        t0_s=np.asarray(f.row_t0_s(), dtype=np.float64)[keep],
        row_spad=rs[keep],
    )


def deviance(model: RunModel, mu: np.ndarray) -> float:
    r"""The run's statistic: multinomial / Poisson deviance, or SST Gaussian (module notes).

    Parameters
    ----------
    model : RunModel
    mu : (n_bins,) ndarray
        Expected counts.

    Returns
    -------
    float
        :math:`D = 2 \sum [n \ln(n/\mu) - (n - \mu)]` (with the no-conversion cell for
        one conversion per cycle), :math:`\sum (n-\mu)^2/V` for ``sst`` and for processed
        values: the sum of squares of :func:`spadscan.calibrate_fit.residuals`, the one
        definition the least-squares fit and this statistic share.
    """
    from spadscan.calibrate_fit import residuals

    return float(np.sum(residuals(model, mu) ** 2))


def _geometry_key(config: Config) -> str:
    import json

    from spadscan.build import trace_key

    return json.dumps(trace_key(config), sort_keys=True, default=str)


def macro_of(run: Run, config: Config, response: OpticalResponse) -> int:
    """The macro-pixel a one-dimensional run was measured on: its ``macro_pixel`` attribute
    (an importer's, e.g. a TMF8829 zone), else ``synth_macro_pixel`` (synth-measurement),
    else the one the instrument reports (:func:`spadscan.histogram.reported_macro_pixel`)."""
    from spadscan.histogram import reported_macro_pixel

    for key in ("macro_pixel", "synth_macro_pixel"):
        if key in run.attrs:
            return int(run.attrs[key])
    return int(reported_macro_pixel(config, response))


def trace_sigma(run: Run, response: OpticalResponse, macro: int) -> float:
    r"""Relative standard error of a run's traced signal level: the prior width of its
    trace scale (:func:`trace_priors`).

    :math:`\sigma_g = \sqrt{(e_m / P_m)^2 + (e_d / P_d)^2}`: :math:`P_m \pm e_m` the
    power ratio of the macro-pixel in the calibration's own trace
    (``OpticalResponse.signal_std_error``), :math:`P_d \pm e_d` the one behind the data
    where the file records it (``synth_power_ratio`` and ``synth_power_ratio_std_error``
    of ``synth-measurement``: a synthetic file's truth is itself a trace); 0 where
    neither is known (no trace scale then).
    """
    pr = float(response.power_ratio_per_macro_pixel()[macro])
    se = float(response.signal_std_error[macro])
    var = (se / pr) ** 2 if pr > 0 and math.isfinite(se) else 0.0
    pd, ed = run.attrs.get("synth_power_ratio"), run.attrs.get("synth_power_ratio_std_error")
    if pd is not None and ed is not None and float(pd) > 0 and math.isfinite(float(ed)):
        var += (float(ed) / float(pd)) ** 2
    return math.sqrt(var)


def trace_priors(models: Sequence[RunModel]) -> dict[str, float]:
    r"""The trace scales of ``models`` and their prior widths: key -> :math:`\sigma_g`.

    The calibration traces its own responses (``build_models``, seed ``--seed``), whose
    power ratio differs from the one behind the data by the trace's Monte-Carlo error
    (3 % at 50 000 rays on the lab preset, up to 30 % per SPAD): with one ``s_sig`` for
    all runs, that per-geometry error is left in the residuals, which the SST's
    10^6-10^7 level counts resolve (docs/calibration.md, SST p-value). So every traced
    geometry :math:`g` has a scale :math:`\epsilon_g` of its traced rows, fitted with the
    Gaussian prior :math:`(\epsilon_g - 1)^2 / \sigma_g^2` added to the statistic
    (issue 12: "the traced power ratios enter with their own standard errors").
    Geometries with :math:`\sigma_g = 0` have none.
    """
    out: dict[str, float] = {}
    for m in models:
        if m.trace_key is not None and m.trace_sigma > 0.0:
            out.setdefault(m.trace_key, float(m.trace_sigma))
    return out


def build_models(
    measurement: Measurement, *, seed: int = 0, rays: int | None = None
) -> list[RunModel]:
    """One :class:`RunModel` per run, tracing each distinct geometry once.

    Parameters
    ----------
    measurement : Measurement
    seed : int
        Seed of the traces.
    rays : int, optional
        Rays per trace [default: the config's ``numerics.rays``].

    Returns
    -------
    list of RunModel

    Scene runs, several macro-pixels and processed values are modelled by
    :func:`spadscan.calibrate_scene.run_models` (one model per macro-pixel).
    """
    from spadscan.histogram import trace_plane_response

    models: list[RunModel] = []
    traced: dict[str, Any] = {}
    scenes: dict[str, Any] = {}
    for run in measurement.runs:
        config = measurement.run_config(run)
        if rays is not None:
            config = config.replace("numerics", rays=int(rays))
        if run.scene is not None or run.counts_kind != "counts" or run.histogram.ndim != 1:
            # scene runs, several macro-pixels, processed values (issue 13)
            from spadscan.calibrate_scene import run_models

            models += run_models(measurement, run, config, seed=seed, traced=traced, scenes=scenes)
            continue
        key = _geometry_key(config)
        if key not in traced:
            rng = np.random.default_rng(np.random.SeedSequence([seed, len(traced)]))
            traced[key] = trace_plane_response(config, rng=rng)
        response = traced[key]
        macro = macro_of(run, config, response)
        models.append(RunModel(run=run, config=config, response=response, macro=macro))
        models[-1].trace_key = f"{TRACE_SCALE}{list(traced).index(key)}"
        models[-1].trace_sigma = trace_sigma(run, response, macro)
        if run.architecture == "sst":
            models[-1].prepare_sst()
    return models


# ----------------------------------------------------------------------------- fitting
@dataclass(frozen=True)
class Fit:
    """A fit of the nuisances and (optionally) effects over a set of runs.

    Attributes
    ----------
    effects : tuple of (name, values)
        Effects at their fitted values (``model`` fixed for dead-time models).
    nuisance : dict
        Fitted ``s_sig``, ``s_bg``, ``t_off``.
    values, errors : dict
        Every free parameter's value and error (from the Jacobian at the minimum).
    statistic : float
        Total statistic at the minimum.
    per_run : dict
        Run name -> statistic.
    n_free : int
        Free parameters.
    valid : bool
        The least-squares solver's verdict (converged).
    calls : int
        Function calls.
    free : tuple of str
        The free parameters' keys, in the order of ``covariance``.
    limits : dict
        Every parameter's fit limits.
    covariance : ndarray
        (n_free, n_free) covariance of the free parameters, in ``free``'s order: what a
        quantity derived from several of them (the 16th phase offset, their rms) takes its
        error from. Empty where the fit made none.
    """

    effects: tuple[tuple[str, dict[str, Any]], ...]
    nuisance: dict[str, float]
    values: dict[str, float]
    errors: dict[str, float]
    statistic: float
    per_run: dict[str, float]
    n_free: int
    valid: bool
    calls: int
    free: tuple[str, ...] = ()
    limits: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def _split(
    values: Mapping[str, float], effects: Sequence[tuple[str, Mapping[str, Any]]]
) -> tuple[dict[str, float], list[tuple[str, dict[str, Any]]]]:
    nuis = {k: float(values[k]) for k in NUISANCES}
    nuis.update({k: float(v) for k, v in values.items() if k.startswith(TRACE_SCALE)})
    out = []
    for i, (name, fixed) in enumerate(effects):
        v = dict(fixed)
        for p in CANDIDATES[name].params:
            key = f"{i}.{name}.{p}"
            if key in values:
                v[p] = float(values[key])
        out.append((name, v))
    return nuis, out


def split_values(
    values: Mapping[str, float], effects: Sequence[tuple[str, Mapping[str, Any]]]
) -> tuple[dict[str, float], list[tuple[str, dict[str, Any]]]]:
    """The nuisances and each effect's values from a fit's flat parameter dict
    (keys ``s_sig``, ..., ``"{i}.{name}.{param}"``), for ``spadscan.calibrate_fit``."""
    return _split(values, effects)


def run_statistics(
    models: Sequence[RunModel],
    nuis: Mapping[str, float],
    eff: Sequence[tuple[str, Mapping[str, Any]]],
) -> list[float]:
    """Each run's statistic, in turn (the expected kernels hold the GIL: threads gained
    nothing, measured in docs/calibration.md; ``spadscan.calibrate_fit`` runs fits in
    processes instead)."""

    def one(m: RunModel) -> float:
        try:
            return deviance(m, m.expected(nuis, eff))
        except Exception:  # a value the simulator refuses: outside the model's domain
            return math.inf

    return [one(m) for m in models]


def fit(
    models: Sequence[RunModel],
    effects: Sequence[tuple[str, Mapping[str, Any]]] = (),
    *,
    start: Mapping[str, float] | None = None,
    fix: Sequence[str] = (),
    progress: Callable[[], Any] | None = None,
    steps: Mapping[str, float] | None = None,
) -> Fit:
    """Fit the nuisances and the effects' free parameters over ``models`` (least squares).

    Parameters
    ----------
    models : sequence of RunModel
    effects : sequence of (name, values)
        Each effect with its fixed values (e.g. ``model``) and starting values;
        its free parameters are ``CANDIDATES[name].params`` (keys
        ``"{i}.{name}.{param}"`` in ``start`` and in the result).
    start : mapping, optional
        Starting values by key (nuisances by name).
    fix : sequence of str
        Keys held at their start.
    progress : callable, optional
        Called after each function evaluation.
    steps : mapping, optional
        Scales by key (e.g. the errors of an earlier fit): the fit's coordinates
        and its finite-difference steps (``calibrate_fit.least_squares_fit``).

    Returns
    -------
    Fit

    Notes
    -----
    The statistic is a sum of squared deviance residuals, minimised by scipy's
    trust-region least squares with Gauss-Newton steps; errors from the inverse
    Gauss-Newton matrix (``spadscan.calibrate_fit``). It replaced Migrad + Hesse, which
    took 3-5 times the model evaluations (docs/calibration.md, Speed).
    """
    init: dict[str, float] = dict(_NUISANCE_START)
    limits: dict[str, tuple[float | None, float | None]] = dict(_NUISANCE_LIMITS)
    priors = trace_priors(models)
    for k, sg in priors.items():  # the trace scales, each with its prior (trace_priors)
        init[k] = 1.0
        limits[k] = (max(1.0 - 10.0 * sg, 0.05), 1.0 + 10.0 * sg)
    for i, (name, vals) in enumerate(effects):
        cand = CANDIDATES[name]
        lim = effect_limits(name, models)
        held = vals.get("held", ())
        for p in cand.params:
            if p in held:  # held at its value in ``vals``: no parameter of the fit
                continue
            key = f"{i}.{name}.{p}"
            init[key] = float(vals.get(p, cand.start[p]))
            limits[key] = lim[p]
    init.update({k: float(v) for k, v in (start or {}).items() if k in init})
    scales: dict[str, float] = {}
    for k in init:
        span = limits[k]
        if k in ("s_sig", "s_bg"):
            scales[k] = 0.05
        elif k in priors:
            scales[k] = priors[k]
        elif k == "t_off":
            scales[k] = 50e-12
        elif span[0] is not None and span[1] is not None:
            scales[k] = max(0.05 * abs(init[k]), 0.01 * (span[1] - span[0]), 1e-15)
        else:
            scales[k] = max(0.05 * abs(init[k]), 1e-15)
    for k, e in (steps or {}).items():
        if k in scales and math.isfinite(e) and e > 0:
            scales[k] = float(e)
    from spadscan.calibrate_fit import least_squares_fit

    return least_squares_fit(models, effects, init, limits, scales, fix, progress)


# ----------------------------------------------------------------------------- goodness of fit
def gof(models: Sequence[RunModel], f: Fit) -> dict[str, Any]:
    """Goodness of fit with each architecture's own noise model (``expected.noise``).

    ``first_photon``: multinomial covariance, bins merged to >= 25 variance
    (docs/expected.md: null p-values uniform); Poisson for ``multi_event`` and
    ``coincidence``; ``sst``: the differenced histogram with its covariance
    (``sst_difference_covariance``, the chain method: null p-values uniform without
    crosstalk, and with Table II crosstalk since the crosstalk response, s24).
    The statistic is summed over runs, plus the prior term of each fitted trace scale
    (:func:`trace_priors`, one degree of freedom each), and its degrees of freedom
    reduced by the free parameters.

    Returns
    -------
    dict
        ``statistic``, ``dof``, ``p_value``, ``per_run`` (name -> chi2, dof, p),
        ``p_value_method``.
    """
    from expected.noise import chi2_test, multinomial_covariance, poisson_covariance, sst_difference

    total, dof = 0.0, 0
    per_run: dict[str, Any] = {}
    approx = processed = False
    for m in models:
        mu = m.expected(f.nuisance, f.effects)
        n = m.counts
        p = mu / m.n_cycles
        custom = getattr(m, "gof_of", None)  # processed values: indicative (calibrate_scene)
        if custom is not None:
            processed = True
            c2, d, pv = custom(mu)
            per_run[m.run.name] = {"statistic": c2, "dof": d, "p_value": pv}
            total += c2
            dof += d
            continue
        if m.one_per_cycle:
            r = chi2_test(n, mu, multinomial_covariance(p, m.n_cycles))
        elif m.run.architecture == "sst":
            approx = True
            from expected.noise import sst_difference_covariance

            sol, tdc = m.cache["last_sol"]
            cov = sst_difference_covariance(sol, tdc, _grid(m), m.n_cycles)
            if m.sst_trace_cov is not None:  # the traced shares' error (prepare_sst)
                cov = cov + m.sst_trace_cov
            r = chi2_test(sst_difference(n), sst_difference(mu), cov)
        else:
            r = chi2_test(n, mu, poisson_covariance(p, m.n_cycles))
        per_run[m.run.name] = {"statistic": r.chi2, "dof": r.dof, "p_value": r.p_value}
        total += r.chi2
        dof += r.dof
    for k, sg in trace_priors(models).items():  # each fitted trace scale: one prior term
        if k in f.nuisance:
            total += ((f.nuisance[k] - 1.0) / sg) ** 2
            dof += 1
    dof = max(dof - f.n_free, 1)
    method = (
        "chi2 of the architecture's noise model (expected.noise), bins merged to >= 25 variance"
        + (
            "; sst: the differenced histogram with the chain covariance of expected.noise "
            "(null p-values uniform without crosstalk, slightly conservative with it: "
            "docs/expected.md section 4)"
            if approx
            else ""
        )
        + (
            "; indicative only for processed values (Gaussian, variance estimated from the "
            "data: spadscan.calibrate_scene.processed_variance)"
            if processed
            else ""
        )
    )
    return {
        "statistic": total,
        "dof": dof,
        "p_value": float(stats.chi2.sf(total, dof)),
        "per_run": per_run,
        "p_value_method": method,
    }


def _grid(m: RunModel) -> Any:
    from expected.architectures import BinGrid

    return BinGrid(float(m.run.bin_s), int(m.run.histogram.shape[-1]), float(m.run.t0_s))


def normalised_residuals(m: RunModel, mu: np.ndarray) -> np.ndarray:
    """``(n - mu) / sqrt(V)`` per bin (V = mu for counts, the SST model variance for sst)."""
    var = m.cache.get("sst_var") if m.run.architecture == "sst" else None
    custom = getattr(m, "variance_of", None)  # processed values (calibrate_scene)
    var = custom(mu) if custom is not None else var
    var = np.maximum(mu, 1e-3) if var is None else var
    return np.asarray((m.counts - mu) / np.sqrt(var))


def residual_structure(models: Sequence[RunModel], f: Fit) -> dict[str, Any]:
    r"""Where the residuals sit: five summaries of the normalised residuals :math:`z_{rk}`.

    - ``relative_to_return``: :math:`Z_j = \sum_r z_{r,k_r+j} / \sqrt{R_j}` over the runs,
      aligned on each run's return bin :math:`k_r` (timing tail, ghost, afterpulsing), over
      lags :math:`j` from -16 bins to the ghost's longest delay (15 ns) or 80 bins, whichever
      is longer: sized in time, so an 8 ps bin sees a ghost 10 ns out; its
      ``ghost_peak_time_s`` is the lag of the largest :math:`Z_j` inside the ghost's delay
      limits (the ghost's start scan adds it);
    - ``fixed_time``: the same at fixed bin across runs (stray light);
    - ``phase``: folded modulo the 16 phases (phase skew);
    - ``signal_scaling`` / ``background_scaling``: Spearman correlation of each run's
      statistic per bin with its detected signal and background (dead-time model,
      efficiency, background scale).

    Each stack gives :math:`\chi^2 = \sum_j Z_j^2` over its positions (dof = positions)
    and the position of the largest :math:`Z_j` (its time [s]); p-values take the
    :math:`z` as independent (approximate where bins correlate).
    """
    zs = [normalised_residuals(m, m.expected(f.nuisance, f.effects)) for m in models]
    out: dict[str, Any] = {}
    # fixed absolute time
    n_max = max(z.size for z in zs)
    acc, cnt = np.zeros(n_max), np.zeros(n_max)
    for z in zs:
        acc[: z.size] += z
        cnt[: z.size] += 1
    stack = acc / np.sqrt(np.maximum(cnt, 1))
    b = float(models[0].run.bin_s)
    t0 = float(models[0].run.t0_s)
    out["fixed_time"] = _stack_summary(stack, t0 + (np.arange(n_max) + 0.5) * b)
    # relative to the return: sized in time, not bins (issue 13: at 8 ps bins 80 bins are
    # 0.64 ns, short of a ghost 0.5-10 ns after its return), to the ghost's longest delay or
    # 80 bins, whichever is longer (so bins of >= 188 ps keep their 80)
    lo = -16
    b = float(models[0].run.bin_s)
    hi = max(80, math.ceil(CANDIDATES["ghost"].limits["delay_s"][1] / b) + 1)
    acc, cnt = np.zeros(hi - lo), np.zeros(hi - lo)
    for m, z in zip(models, zs, strict=True):
        k_r = int(round((m.return_s - m.run.t0_s) / m.run.bin_s))
        for j in range(lo, hi):
            if 0 <= k_r + j < z.size:
                acc[j - lo] += z[k_r + j]
                cnt[j - lo] += 1
    stack = np.where(cnt > 0, acc / np.sqrt(np.maximum(cnt, 1)), 0.0)
    lags = np.arange(lo, hi)
    keep = (cnt > 0) | (lags < 80)  # lags no run reaches beyond the first 80 bins: not counted
    out["relative_to_return"] = _stack_summary(stack[keep], (lags * b)[keep])
    # where a ghost would sit: the largest Z_j at a lag inside the ghost's delay limits
    g_lo, g_hi = CANDIDATES["ghost"].limits["delay_s"]
    inside = (lags * b > g_lo) & (lags * b < g_hi) & (cnt > 0)
    out["relative_to_return"]["ghost_peak_time_s"] = (
        float(lags[inside][int(np.argmax(stack[inside]))] * b) if np.any(inside) else None
    )
    # phases
    acc, cnt = np.zeros(_N_PHASES), np.zeros(_N_PHASES)
    for z in zs:
        ph = np.arange(z.size) % _N_PHASES
        np.add.at(acc, ph, z)
        np.add.at(cnt, ph, 1)
    stack = acc / np.sqrt(np.maximum(cnt, 1))
    stack = stack - stack.mean()  # a common level is the nuisances', not the phases'
    out["phase"] = {
        "chi2": float(np.sum(stack**2)),
        "dof": _N_PHASES - 1,
        "p_value": float(stats.chi2.sf(np.sum(stack**2), _N_PHASES - 1)),
        "per_phase": [float(v) for v in stack],
    }
    per_bin = np.array([float(np.mean(z**2)) for z in zs])
    sig = np.array(
        [float(m.run.attrs.get("synth_signal_photons_per_cycle", np.nan)) for m in models]
    )
    if not np.all(np.isfinite(sig)):
        sig = np.array(
            [float(m.run.reflectivity or 0.0) / float(m.run.distance_m or 1.0) ** 2 for m in models]
        )
    bg = np.array([float(m.run.ambient_irradiance_w_m2) for m in models])
    for key, x in (("signal_scaling", sig), ("background_scaling", bg)):
        if len(models) >= 3 and np.ptp(x) > 0 and np.ptp(per_bin) > 0:
            rho, p = stats.spearmanr(x, per_bin)
            out[key] = {"spearman_rho": float(rho), "p_value": float(p)}
        else:
            out[key] = {"spearman_rho": None, "p_value": None}
    out["per_run_chi2_per_bin"] = {
        m.run.name: float(v) for m, v in zip(models, per_bin, strict=True)
    }
    return out


def _stack_summary(stack: np.ndarray, times_s: np.ndarray) -> dict[str, Any]:
    j = int(np.argmax(stack))
    c2 = float(np.sum(stack**2))
    return {
        "chi2": c2,
        "dof": int(stack.size),
        "p_value": float(stats.chi2.sf(c2, stack.size)),
        "peak_time_s": float(times_s[j]),
        "peak_z": float(stack[j]),
    }


# ----------------------------------------------------------------------------- candidates
@dataclass(frozen=True)
class CandidateResult:
    """One candidate fitted on top of the baseline."""

    effect: str
    fit: Fit
    params: dict[str, Any]
    param_errors: dict[str, Any]
    delta_statistic: float
    delta_ic: float
    n_params: int
    joint: bool = False


def _ic_penalty(n_params: int, n_bins: int) -> float:
    # BIC (Schwarz 1978): k ln n; with the measured threshold on top (calibrate's ``threshold``)
    return n_params * math.log(max(n_bins, 2))


def _n_effect_params(effect: tuple[str, Mapping[str, Any]]) -> int:
    """Free parameters of one effect in a fit: its catalogue parameters less the held ones."""
    name, values = effect
    held = values.get("held", ())
    return sum(p not in held for p in CANDIDATES[name].params)


def _free_covariance(f: Fit, keys: Sequence[str]) -> np.ndarray:
    """The covariance of ``keys`` from ``f``; a key that was not free has variance 0.

    Without a covariance (a fit made before it was kept): the errors on the diagonal.
    """
    if f.covariance.shape == (len(f.free), len(f.free)) and f.free:
        where = {k: i for i, k in enumerate(f.free)}
        idx = np.array([where.get(k, -1) for k in keys], dtype=np.int64)
        free = idx >= 0
        out = np.zeros((len(keys), len(keys)))
        out[np.ix_(free, free)] = f.covariance[np.ix_(idx[free], idx[free])]
        return out
    return np.diag([float(f.errors.get(k, 0.0)) ** 2 for k in keys])


def skew_errors(
    free_offsets_s: np.ndarray, covariance: np.ndarray
) -> tuple[np.ndarray, float, np.ndarray, float]:
    r"""The 16 phase offsets, their rms and the errors of both, from the 15 fitted ones.

    The 16th offset is :math:`d_{16} = -\sum_{p<16} d_p` (mean zero), so the offsets are
    :math:`d = A x` with :math:`A = (I; -\mathbf{1}^T)` and their covariance
    :math:`A C A^T`; the rms :math:`\sigma = \sqrt{\sum_p d_p^2 / 16}` has the gradient
    :math:`\partial\sigma/\partial x_p = (d_p - d_{16}) / (16\,\sigma)` and the error
    :math:`\sqrt{g^T C g}` (linear error propagation, e.g. Barlow, *Statistics*, 1989,
    sec. 4.3.3). The 15 fitted offsets are correlated through the mean-zero constraint,
    which the 16th's error needs: taken as independent, it came out ~4 times too large.

    >>> d, s, e, es = skew_errors(np.full(15, 1e-12), np.eye(15) * 1e-26)
    >>> round(float(d[-1]) * 1e12, 6), round(float(e[-1]) * 1e12, 6)  # sqrt(15) * 0.1 ps
    (-15.0, 0.387298)
    """
    x = np.asarray(free_offsets_s, dtype=float)
    c = np.asarray(covariance, dtype=float)
    a = np.vstack([np.eye(x.size), -np.ones((1, x.size))])
    off = a @ x
    sigma = float(np.sqrt(np.mean(off**2)))
    e_off = np.sqrt(np.maximum(np.diag(a @ c @ a.T), 0.0))
    g = (off[:-1] - off[-1]) / (off.size * max(sigma, 1e-30))
    e_sigma = float(np.sqrt(max(float(g @ c @ g), 0.0)))
    return off, sigma, e_off, e_sigma


def _report_params(name: str, f: Fit, index: int) -> tuple[dict[str, Any], dict[str, Any]]:
    vals: dict[str, Any] = {}
    errs: dict[str, Any] = {}
    eff = dict(f.effects[index][1])
    for p in CANDIDATES[name].params:
        key = f"{index}.{name}.{p}"
        if key in f.values:
            vals[p] = f.values[key]
            errs[p] = f.errors[key]
        else:  # held at its given value (``held``): not fitted, no error
            vals[p] = eff[p]
            errs[p] = None
    if name == "tdc_phase_skew":
        keys = [f"{index}.{name}.offset_{p}_s" for p in range(_N_PHASES - 1)]
        off, sigma, e_off, e_sigma = skew_errors(
            np.array([vals[f"offset_{p}_s"] for p in range(_N_PHASES - 1)]),
            _free_covariance(f, keys),
        )
        return (
            {"offsets_s": [float(v) for v in off], "sigma_s": sigma},
            {"offsets_s": [float(v) for v in e_off], "sigma_s": e_sigma},
        )
    if name == "dead_time_model":
        vals = {"model": eff["model"], **vals}
        errs = {"model": None, **errs}
    return vals, errs


def fit_candidate(
    name: str,
    models: Sequence[RunModel],
    base: Fit,
    structure: Mapping[str, Any],
    progress: Callable[[], Any] | None = None,
    *,
    joint: bool = False,
) -> CandidateResult:
    """Fit one catalogue effect on top of ``base``, the best of its starts.

    With ``joint=False`` (the screen) the nuisances stay at ``base``'s values and only
    the effect's parameters move: its improvement is then a lower bound of the joint
    one. ``joint=True`` frees the nuisances too (from the screen's best start).
    """
    n_bins = sum(int(m.run.histogram.shape[-1]) for m in models)
    idx = len(base.effects)
    start = {k: base.values[k] for k in base.values}
    fixed = tuple(base.values) if not joint else ()
    tries: list[tuple[tuple[str, dict[str, Any]], ...]] = []
    if name == "dead_time_model":
        # each other model twice: at the configured dead time (no free parameter) and with
        # the dead time fitted (one); the better delta IC (docs/calibration.md, Dead-time swap)
        spad = models[0].config.spad
        for model in DEAD_TIME_MODELS:
            if model != spad.dead_time_model:
                for held in (("dead_time_s",), ()):
                    values: dict[str, Any] = {"model": model, "dead_time_s": spad.dead_time_s}
                    if held:
                        values["held"] = held
                    tries.append((*base.effects, (name, values)))
    else:
        from spadscan.calibrate_fit import scan_starts

        for s in scan_starts(name, models, base, structure, progress):
            tries.append((*base.effects, (name, s)))
    best: Fit | None = None
    k = 0
    for effects in tries:
        f = fit(models, effects, start=start, fix=fixed, progress=progress)
        k_f = _n_effect_params(effects[-1])
        if (
            best is None
            or (k_f == k and f.statistic < best.statistic)
            or (
                k_f != k
                and f.statistic + _ic_penalty(k_f, n_bins) < best.statistic + _ic_penalty(k, n_bins)
            )
        ):
            best, k = f, k_f
    assert best is not None
    params, errors = _report_params(name, best, idx)
    dstat = base.statistic - best.statistic
    return CandidateResult(
        effect=name,
        fit=best,
        params=params,
        param_errors=errors,
        delta_statistic=dstat,
        delta_ic=dstat - _ic_penalty(k, n_bins),
        n_params=k,
        joint=joint,
    )


def refit_joint(
    c: CandidateResult,
    models: Sequence[RunModel],
    base: Fit,
    progress: Callable[[], Any] | None = None,
) -> CandidateResult:
    """The candidate with the nuisances freed, from its screened values.

    ``dead_time_model``: every variant of :func:`fit_candidate` (each other model, held
    and free) is refitted, and the best delta IC kept: the screen's choice of the model
    was made at the baseline's nuisances, which the wrong model's misfit has pulled
    (a paralyzable file at 100 klux screened best as non-paralyzable with the trace
    scales free; the joint fits tell them apart by 160). The same as
    :func:`pick_joint` of :func:`refit_variant` over :func:`joint_variants`, which
    :func:`calibrate` spreads over its workers one variant at a time.
    """
    fits = [refit_variant(c, models, base, e, progress) for e in joint_variants(c, models, base)]
    return pick_joint(c, models, base, fits)


def joint_variants(
    c: CandidateResult, models: Sequence[RunModel], base: Fit
) -> list[tuple[tuple[str, dict[str, Any]], ...]]:
    """The effects of each joint refit of ``c`` (:func:`refit_joint`): the screened
    effect; for ``dead_time_model`` each other model, held and free."""
    if c.effect != "dead_time_model":
        return [c.fit.effects]
    spad = models[0].config.spad
    return [
        (*base.effects, (c.effect, v))
        for model in DEAD_TIME_MODELS
        if model != spad.dead_time_model
        for v in (
            {"model": model, "dead_time_s": spad.dead_time_s, "held": ("dead_time_s",)},
            {"model": model, "dead_time_s": spad.dead_time_s},
        )
    ]


def refit_variant(
    c: CandidateResult,
    models: Sequence[RunModel],
    base: Fit,
    effects: tuple[tuple[str, dict[str, Any]], ...],
    progress: Callable[[], Any] | None = None,
) -> Fit:
    """One joint refit of :func:`refit_joint`: ``effects`` with the nuisances free, from
    the screen's values (another variant: from the screen's nuisances); a refit of the
    screened effect that stops worse than its start keeps the screen's values."""
    steps = {k: e for k, e in {**base.errors, **c.fit.errors}.items() if e > 0}
    start = {**c.fit.values}
    if effects != c.fit.effects:  # another variant: from the screen's nuisances
        start = {
            key: v for key, v in start.items() if "." not in key or key.startswith(TRACE_SCALE)
        }
    f = fit(models, effects, start=start, progress=progress, steps=steps)
    if effects == c.fit.effects and f.statistic > c.fit.statistic:
        # the fit stopped worse than its start: keep the screen
        f = dataclasses.replace(
            c.fit,
            errors={**c.fit.errors, **{key: f.errors[key] for key in f.errors}},
            free=f.free,
            covariance=f.covariance,
        )
    return f


def pick_joint(
    c: CandidateResult, models: Sequence[RunModel], base: Fit, fits: Sequence[Fit]
) -> CandidateResult:
    """The joint candidate from its refits (:func:`joint_variants` order): the least
    statistic plus BIC penalty, the first of equals."""
    n_bins = sum(int(m.run.histogram.shape[-1]) for m in models)
    best: tuple[float, Fit, int] | None = None
    for f in fits:
        k = _n_effect_params(f.effects[-1])
        score = f.statistic + _ic_penalty(k, n_bins)
        if best is None or score < best[0]:
            best = (score, f, k)
    assert best is not None
    _, f, k = best
    params, errors = _report_params(c.effect, f, len(base.effects))
    dstat = base.statistic - f.statistic
    return CandidateResult(
        effect=c.effect,
        fit=f,
        params=params,
        param_errors=errors,
        delta_statistic=dstat,
        delta_ic=dstat - _ic_penalty(k, n_bins),
        n_params=k,
        joint=True,
    )


def refine_sst(
    models: Sequence[RunModel],
    f: Fit,
    progress: Callable[[], Any] | None = None,
    iterations: int = 1,
) -> Fit:
    r"""The named effects' values and errors with the SST covariance at the fitted point.

    The fit's SST whitening is the covariance at the believed config
    (:meth:`RunModel.prepare_sst`), held fixed so that every candidate's statistic is
    on one scale (the selection's delta statistics compare them). A named effect moves
    the histogram that much (a 30 % ghost adds its own pulses) that the variance there is
    not the believed one, which weights the bins wrongly: on Monte-Carlo replicas of a
    3 ns / 0.3 ghost (same trace, 12 seeds) the fitted delays scattered 3.0 times, the
    ratios 2.2 times their reported errors (docs/calibration.md, SST p-value). Here the
    covariance is recomputed at ``f``'s values and the fit repeated from them
    (iteratively reweighted generalised least squares, e.g. Seber and Wild, *Nonlinear
    Regression*, 1989, sec. 2.8.8), on copies of the models (serial: a worker pool's
    models keep the believed covariance). ``statistic`` and ``per_run`` stay ``f``'s
    (the selection's scale); values, effects, nuisances and errors are the refit's.
    Without an effect or an SST run: ``f`` itself; ``f`` too where the covariance at the
    fitted point is not positive definite (the chain covariance at an irregular phase
    skew on a bright run, docs/calibration.md, Phase skew range): the named effect then
    keeps the fit on the believed covariance.
    """
    if not f.effects or not any(
        m.run.architecture == "sst" and m.sst_whitener is not None for m in models
    ):
        return f
    copies = [dataclasses.replace(m) for m in models]
    g = f
    for _ in range(iterations):
        for c in copies:
            if c.run.architecture == "sst" and c.sst_whitener is not None:
                try:
                    c.prepare_sst(g.nuisance, g.effects)
                except np.linalg.LinAlgError:
                    try:  # the jitter term's known indefiniteness (docs/calibration.md)
                        c.prepare_sst(g.nuisance, g.effects, jitter=False)
                    except np.linalg.LinAlgError:
                        return f
        steps = {k: e for k, e in g.errors.items() if e > 0}
        fixed = [k for k in g.values if k not in g.free]
        g = fit(copies, g.effects, start=g.values, fix=fixed, progress=progress, steps=steps)
    return dataclasses.replace(
        f,
        effects=g.effects,
        nuisance=g.nuisance,
        values=g.values,
        errors=g.errors,
        valid=g.valid,
        calls=f.calls + g.calls,
        free=g.free,
        covariance=g.covariance,
    )


# ----------------------------------------------------------------------------- gain
def cmm_time_s(h: np.ndarray, bin_s: float, t0_s: float, window_s: float) -> float:
    r"""Centre of mass around the peak after background subtraction (the ``cmm`` idea).

    :math:`\hat t = \sum_k (h_k - \bar b) t_k / \sum_k (h_k - \bar b)` over the bins within
    ``window_s / 2`` of the peak, :math:`\bar b` the median of the histogram
    (background), negative excess clipped to zero. Applied alike to the measured and the
    expected histogram, so their difference is the model's range error.
    """
    h = np.asarray(h, dtype=np.float64)
    k = int(np.argmax(h))
    half = max(int(round(window_s / 2 / bin_s)), 1)
    lo, hi = max(k - half, 0), min(k + half + 1, h.size)
    w = np.clip(h[lo:hi] - float(np.median(h)), 0.0, None)
    t = t0_s + (np.arange(lo, hi) + 0.5) * bin_s
    return float(np.sum(w * t) / np.sum(w)) if w.sum() > 0 else float(t0_s + (k + 0.5) * bin_s)


def _range_m(m: RunModel, h: np.ndarray) -> float:
    return (
        0.5
        * C_M_S
        * cmm_time_s(h, float(m.run.bin_s), float(m.run.t0_s), float(m.config.tdc.depth_window_s))
    )


def holdout_sets(models: Sequence[RunModel], spec: str) -> list[list[int]]:
    """Indices of the held-out runs per fold: one run each, or the named runs as one fold."""
    if spec == "leave-one-run-out":
        return [[i] for i in range(len(models))] if len(models) > 1 else []
    names = [s.strip() for s in spec.split(",") if s.strip()]
    index: dict[str, list[int]] = {}
    for i, m in enumerate(models):  # a run of several macro-pixels holds out all of them
        index.setdefault(m.run.name, []).append(i)
        if "parent_run" in m.run.attrs:
            index.setdefault(str(m.run.attrs["parent_run"]), []).append(i)
    for n in names:
        if n not in index:
            raise ConfigError(f"--holdout: no run {n!r} in the file")
    fold = sorted({i for n in names for i in index[n]})
    if len(fold) >= len(models):
        raise ConfigError("--holdout: every run held out leaves nothing to fit")
    return [fold]


def _per_run_stats(models: Sequence[RunModel], f: Fit, values: Mapping[str, float]) -> np.ndarray:
    return _per_run_stats_many(models, f, [values])[0]


def _per_run_stats_many(
    models: Sequence[RunModel], f: Fit, changes: Sequence[Mapping[str, float]]
) -> list[np.ndarray]:
    """Each run's statistic at ``f.values`` updated by each of ``changes``.

    A run's statistic depends on the nuisances, the effects and its own trace scale only,
    so a run is evaluated once per distinct value of those (the other trace scales of a
    point do not enter), and the evaluations are spread over the workers
    (``calibrate_fit.Evaluator.run_statistics``): the same numbers as each run evaluated
    at each point.
    """
    from spadscan.calibrate_fit import active_evaluator

    points = [{**f.values, **c} for c in changes]
    keys = sorted(f.values)
    first: dict[tuple[int, tuple[float, ...]], int] = {}  # (run, what it reads) -> point
    where: list[list[tuple[int, tuple[float, ...]]]] = []
    for p_i, vals in enumerate(points):
        row = []
        for r, m in enumerate(models):
            read = tuple(
                float(vals[k]) for k in keys if not k.startswith(TRACE_SCALE) or k == m.trace_key
            )
            first.setdefault((r, read), p_i)
            row.append((r, read))
        where.append(row)
    todo: dict[int, list[int]] = {}
    for (r, _), p_i in first.items():
        todo.setdefault(p_i, []).append(r)
    order = sorted(todo)
    got = active_evaluator(models).run_statistics(
        f.effects, [points[p_i] for p_i in order], [todo[p_i] for p_i in order]
    )
    value: dict[tuple[int, tuple[float, ...]], float] = {}
    for p_i, stats_ in zip(order, got, strict=True):
        for r, v in zip(todo[p_i], stats_, strict=True):
            value[(r, where[p_i][r][1])] = v
    return [np.array([value[w] for w in row]) for row in where]


def loo_values(
    models: Sequence[RunModel], f: Fit, progress: Callable[[], Any] | None = None
) -> list[dict[str, float]]:
    r"""Approximate leave-one-run-out fits: one Newton step from the full fit per run.

    Removing run :math:`j` changes the statistic to :math:`D_{-j} = \sum_{r \ne j} D_r`;
    from the full minimum :math:`\hat\theta`,
    :math:`\theta_{-j} = \hat\theta - H_{-j}^{-1} \nabla D_{-j}` with the per-run
    gradients and Hessians :math:`\nabla D_r`, :math:`H_r` by finite differences
    (steps of a fifth of each parameter's error; :math:`1 + 2k + k(k-1)/2` evaluations of
    all runs for :math:`k` free parameters), clipped to the limits. Exact for a
    quadratic statistic; the approximate leave-one-out of Rad & Maleki (JRSS B 82,
    965, 2020) for the smooth likelihoods here. Parameters at a limit (an effect fitted
    to zero) stay there. The trace scales' priors (:func:`trace_priors`) stay in
    :math:`D_{-j}`: a run alone in its geometry is predicted at its prior's pull.
    """
    keys = [k for k in f.free if f.errors.get(k, 0.0) > 0.0]
    lim = f.limits
    at_limit = []
    for k in keys:
        lo, hi = lim.get(k, (None, None))
        e = f.errors[k]
        v = f.values[k]
        at_limit.append(
            (lo is not None and v - lo < 0.2 * e) or (hi is not None and hi - v < 0.2 * e)
        )
    keys = [k for k, a in zip(keys, at_limit, strict=True) if not a]
    k_n = len(keys)
    h = np.array([0.2 * f.errors[k] for k in keys])
    changes: list[dict[str, float]] = [{}]
    for i, k in enumerate(keys):
        changes += [{k: f.values[k] + h[i]}, {k: f.values[k] - h[i]}]
    pairs = [(i, j) for i in range(k_n) for j in range(i + 1, k_n)]
    for i, j in pairs:
        changes.append({keys[i]: f.values[keys[i]] + h[i], keys[j]: f.values[keys[j]] + h[j]})
    got = _per_run_stats_many(models, f, changes)
    if progress is not None:
        for _ in range(k_n + len(pairs)):
            progress()
    d0 = got[0]
    plus = [got[1 + 2 * i] for i in range(k_n)]
    minus = [got[2 + 2 * i] for i in range(k_n)]
    r_n = len(models)
    grad = np.zeros((r_n, k_n))
    hess = np.zeros((r_n, k_n, k_n))
    for i in range(k_n):
        grad[:, i] = (plus[i] - minus[i]) / (2 * h[i])
        hess[:, i, i] = (plus[i] - 2 * d0 + minus[i]) / h[i] ** 2
    for (i, j), both in zip(pairs, got[1 + 2 * k_n :], strict=True):
        hij = (both - plus[i] - plus[j] + d0) / (h[i] * h[j])
        hess[:, i, j] = hess[:, j, i] = hij
    out = []
    g_all, h_all = grad.sum(0), hess.sum(0)
    priors = trace_priors(models)
    for i, k in enumerate(keys):  # the trace scales' priors, in no run's statistic
        if k in priors:
            g_all[i] += 2.0 * (f.values[k] - 1.0) / priors[k] ** 2
            h_all[i, i] += 2.0 / priors[k] ** 2
    for r in range(r_n):
        vals = dict(f.values)
        if k_n:
            hm = h_all - hess[r]
            gm = g_all - grad[r]
            try:
                step = -np.linalg.solve(hm, gm)
            except np.linalg.LinAlgError:
                step = np.zeros(k_n)
            if not np.all(np.isfinite(step)):
                step = np.zeros(k_n)
            for i, k in enumerate(keys):
                lo, hi = lim.get(k, (None, None))
                v = f.values[k] + float(step[i])
                v = v if lo is None else max(v, lo)
                v = v if hi is None else min(v, hi)
                vals[k] = v
        out.append(vals)
    return out


def held_out_gain(
    models: Sequence[RunModel],
    holdout: str,
    base: Fit,
    extended: Fit,
    progress: Callable[[], Any] | None = None,
) -> dict[str, Any]:
    """Held-out statistic of baseline and extended model, each fitted without the held-out runs.

    ``leave-one-run-out``: every run in turn, the fit without it by :func:`loo_values`
    (one Newton step, all parameters); named runs: one exact refit (Migrad) on the
    others. ``relative_gain = (D_base - D_ext) / D_base`` over the held-out runs.
    Range bias: CMM (:func:`cmm_time_s`) of the measured and of the expected histograms
    of the held-out runs, minus the target distance.
    """
    same = not extended.effects
    pairs: list[tuple[list[int], dict[str, float], dict[str, float]]] = []
    if holdout == "leave-one-run-out":
        vb = loo_values(models, base, progress)
        ve = vb if same else loo_values(models, extended, progress)
        pairs = [([i], vb[i], ve[i]) for i in range(len(models))]
    else:
        (fold,) = holdout_sets(models, holdout)
        train = [m for i, m in enumerate(models) if i not in fold]
        fb = fit(train, base.effects, start=base.values, progress=progress)
        fe = fb if same else fit(train, extended.effects, start=extended.values, progress=progress)
        pairs = [(fold, fb.values, fe.values)]
    d_base = d_ext = 0.0
    rb: dict[str, list[float]] = {"measured": [], "baseline": [], "extended": []}
    for fold, vb_, ve_ in pairs:
        nb, eb = _split(vb_, base.effects)
        ne, ee = _split(ve_, extended.effects)
        for i in fold:
            m = models[i]
            mub = m.expected(nb, eb)
            d_base += deviance(m, mub)
            mue = m.expected(ne, ee)
            d_ext += deviance(m, mue)
            truth = float(m.run.distance_m or 0.0)
            rb["measured"].append(_range_m(m, m.counts) - truth)
            rb["baseline"].append(_range_m(m, mub) - truth)
            rb["extended"].append(_range_m(m, mue) - truth)
    rel = (d_base - d_ext) / d_base if d_base > 0 else 0.0
    return {
        "held_out_baseline": d_base,
        "held_out_extended": d_ext,
        "relative_gain": rel,
        "range_bias_m": rb,
    }


# ----------------------------------------------------------------------------- procedure
@dataclass(frozen=True)
class CalibrationResult:
    """Everything ``spadscan calibrate`` reports (``to_dict`` is the issue's JSON)."""

    baseline: Fit
    baseline_gof: dict[str, Any]
    structure: dict[str, Any]
    candidates: tuple[CandidateResult, ...]
    named: tuple[str, ...]
    extended: Fit
    gain: dict[str, Any]
    threshold: float
    steps: tuple[dict[str, Any], ...]
    detection: tuple[dict[str, Any], ...] = ()
    """This file's detection limits (:func:`detection_limits`), for ``report.md``."""

    def to_dict(self, config_path: str | None) -> dict[str, Any]:
        """The JSON of issue 12, exactly its keys."""
        ext_params: dict[str, Any] = {}
        for i, (name, _) in enumerate(self.extended.effects):
            ext_params[name] = _report_params(name, self.extended, i)[0]
        return {
            "baseline": {
                "statistic": self.baseline_gof["statistic"],
                "dof": self.baseline_gof["dof"],
                "p_value": self.baseline_gof["p_value"],
                "nuisance": {
                    **self.baseline.nuisance,
                    "errors": {k: self.baseline.errors[k] for k in self.baseline.nuisance},
                },
                "residual_structure": {
                    **self.structure,
                    "p_value_method": self.baseline_gof["p_value_method"],
                    "fit_statistic": self.baseline.statistic,
                },
            },
            "candidates": [
                {
                    "effect": c.effect,
                    "params": c.params,
                    "param_errors": c.param_errors,
                    "delta_statistic": c.delta_statistic,
                    "delta_ic": c.delta_ic,
                }
                for c in self.candidates
            ],
            "named_cause": list(self.named),
            "extended": {
                "config_path": config_path,
                "params": {"nuisance": dict(self.extended.nuisance), **ext_params},
            },
            "gain": self.gain,
        }


REFERENCE_MAGNITUDES: dict[str, dict[str, Any]] = {
    "afterpulsing": {"prob": 0.005, "tau_s": 100e-9},
    "timing_tail": {"fraction": 0.05, "tau_s": 1e-9},
    "stray_light": {"delay_s": 10e-9, "photons_per_cycle": 0.005},
    "ghost": {"delay_s": 3e-9, "ratio": 0.05},
    "tdc_phase_skew": {"offsets_s": [20e-12 * (-1) ** p for p in range(_N_PHASES)]},
}
"""The magnitude at which :func:`detection_limits` asks whether a file could show an
effect: the small ends of issue 12's ranges (a phase skew of 20 ps rms, alternating).
``dead_time_model``: each other model at the configured dead time."""


def detection_limits(
    models: Sequence[RunModel],
    base: Fit,
    threshold: float = 10.0,
    candidates: Sequence[str] = tuple(CANDIDATES),
) -> list[dict[str, Any]]:
    r"""What this file could have shown: each candidate's Asimov delta statistic at
    :data:`REFERENCE_MAGNITUDES`, against what naming it needs.

    The Asimov data set (Cowan, Cranmer, Gross & Vitells, EPJ C 71, 1554 (2011)) is the
    expected histogram with the effect, :math:`\mu_A`, at the baseline's nuisances; its
    delta statistic is the baseline's statistic on it with the nuisances refitted,
    :math:`\min_\delta |r_0 + J \delta|^2` to first order: :math:`r_0` the residuals of
    the baseline expectation against :math:`\mu_A` and the trace scales' prior terms,
    :math:`J` their derivative in the nuisances and trace scales (forward differences,
    steps of the baseline's errors), less the same minimum without the effect (the
    priors' part alone). That costs one model evaluation per nuisance plus one per
    entry (``benchmarks/calibrate_asimov.py`` refits instead). Below ``needed``
    (threshold plus the candidate's BIC penalty) the effect at that magnitude cannot be
    named from this file, however good the fit; it is the median of what a file with
    the effect would show (docs/calibration.md, Detection power).

    Returns
    -------
    list of dict
        ``effect``, ``params``, ``asimov_delta_statistic``, ``needed`` and
        ``median_named`` (the Asimov value above ``needed``: a file with the effect at
        that magnitude would be named more often than not).
    """
    from spadscan.calibrate_fit import residuals

    nuis = dict(base.nuisance)
    n_bins = sum(int(m.run.histogram.shape[-1]) for m in models)
    mu0 = [m.expected(nuis) for m in models]
    priors = trace_priors(models)
    keys = [*NUISANCES, *(k for k in priors if k in nuis)]
    steps = {"s_sig": 0.01, "s_bg": 0.01, "t_off": 10e-12}
    dmu: list[list[np.ndarray]] = []
    # the trace scales' priors: rows (eps - 1) / sigma of the residual vector
    p0 = np.array([(nuis[k] - 1.0) / priors[k] for k in keys[len(NUISANCES) :]])
    jp = np.zeros((p0.size, len(keys)))
    for j, k in enumerate(keys):
        h = float(base.errors.get(k) or 0.0) or steps.get(k, 0.01)
        dmu.append(
            [m.expected({**nuis, k: nuis[k] + h}) - mu for m, mu in zip(models, mu0, strict=True)]
        )
        if j >= len(NUISANCES):
            jp[j - len(NUISANCES), j] = h / priors[k]
    spad = models[0].config.spad
    entries: list[tuple[str, dict[str, Any]]] = []
    for name in candidates:
        if name == "dead_time_model":
            entries += [
                (name, {"model": m, "dead_time_s": spad.dead_time_s, "held": ("dead_time_s",)})
                for m in DEAD_TIME_MODELS
                if m != spad.dead_time_model
            ]
        elif name in REFERENCE_MAGNITUDES:
            entries.append((name, dict(REFERENCE_MAGNITUDES[name])))
    out: list[dict[str, Any]] = []
    for name, values in entries:
        r0: list[np.ndarray] = []
        cols: list[list[np.ndarray]] = [[] for _ in keys]
        asimov: float | None = None
        try:
            for i, m in enumerate(models):
                run = m.run
                mu_a = m.expected(nuis, [(name, values)])
                m.run = dataclasses.replace(run, histogram=mu_a)
                try:
                    r = residuals(m, mu0[i])
                    r0.append(r)
                    for j in range(len(keys)):
                        cols[j].append(residuals(m, mu0[i] + dmu[j][i]) - r)
                finally:
                    m.run = run
            jac = np.vstack([np.column_stack([np.concatenate(c) for c in cols]), jp])
            # min over the nuisances of the statistic with the effect, less the same
            # without it (only the priors' rows then): both to first order
            stats_ = []
            for res in (
                np.concatenate([*r0, p0]),
                np.concatenate([np.zeros(jac.shape[0] - p0.size), p0]),
            ):
                delta = np.linalg.lstsq(jac, -res, rcond=None)[0]
                stats_.append(float(np.sum((res + jac @ delta) ** 2)))
            asimov = stats_[0] - stats_[1]
        except Exception:  # a magnitude the simulator refuses on these runs: no limit
            asimov = None
        need = threshold + _ic_penalty(_n_effect_params((name, values)), n_bins)
        out.append(
            {
                "effect": name,
                "params": {p: v for p, v in values.items() if p != "held"},
                "asimov_delta_statistic": asimov,
                "needed": need,
                "median_named": None if asimov is None else asimov > need,
            }
        )
    return out


DEFAULT_THRESHOLD = 10.0
"""Delta IC (BIC units) a candidate must exceed to be named: measured on null files
(docs/calibration.md, benchmarks/bench_calibrate.py)."""


def stage_count(n_candidates: int, max_effects: int) -> int:
    """Upper bound of the stages :func:`calibrate` reports to its progress callback."""
    return 2 + n_candidates * max(max_effects, 1)


def calibrate(
    models: Sequence[RunModel],
    *,
    max_effects: int = 2,
    holdout: str = "leave-one-run-out",
    threshold: float = DEFAULT_THRESHOLD,
    candidates: Sequence[str] = tuple(CANDIDATES),
    progress: Callable[[int], Any] | None = None,
    workers: int = 1,
) -> CalibrationResult:
    """Baseline, candidates, forward selection and held-out gain (module notes, issue 12).

    Parameters
    ----------
    models : sequence of RunModel
    max_effects : int
        Forward selection stops after this many named effects.
    holdout : str
        ``leave-one-run-out`` or comma-separated run names (one fold).
    threshold : float
        A candidate is named when its ``delta_ic`` (BIC) exceeds this.
    candidates : sequence of str
        Catalogue effects to try.
    progress : callable, optional
        Called with 1 after each stage: the baseline, each candidate of each
        selection step, the gain (at most :func:`stage_count` calls).
    workers : int
        Processes for the fits' Jacobians (``calibrate_fit.parallel``): the same
        numbers for any value.

    Returns
    -------
    CalibrationResult
    """
    from spadscan.calibrate_fit import one_blas_thread, parallel

    with one_blas_thread(), parallel(models, workers):  # workers fork inside the limit
        return _calibrate(models, max_effects, holdout, threshold, candidates, progress)


def _calibrate(
    models: Sequence[RunModel],
    max_effects: int,
    holdout: str,
    threshold: float,
    candidates: Sequence[str],
    progress: Callable[[int], Any] | None,
) -> CalibrationResult:
    from spadscan.calibrate_fit import joint_variant, map_fits, screen_candidate

    folds = holdout_sets(models, holdout) if holdout != "leave-one-run-out" else [[0]]

    def tick(n: int) -> None:
        if progress is not None:
            progress(n)

    base = fit(models)
    tick(1)
    base_gof = gof(models, base)
    structure = residual_structure(models, base)
    detection = detection_limits(models, base, threshold, candidates)
    current = base
    named: list[str] = []
    ranked: list[CandidateResult] = []
    steps: list[dict[str, Any]] = []
    remaining = list(candidates)
    for step in range(max(max_effects, 1)):
        st = structure if step == 0 else residual_structure(models, current)
        # the candidates are independent fits: spread over the worker processes
        results = map_fits(screen_candidate, [(n, current, st) for n in remaining], models)
        tick(len(results))
        results.sort(key=lambda c: -c.delta_ic)
        # the joint fit (nuisances free) for the leader, and for any other the screen
        # leaves within reach of it
        if results and results[0].delta_ic > threshold:
            top = results[0].delta_ic
            todo = [c for c in results if c.delta_ic > min(threshold, top / 2)]
            # each refit its own task (the dead-time swap's four variants too: one task of
            # them took half the step's CPU, docs/calibration.md, Speed, s24)
            tasks = [(c, current, e) for c in todo for e in joint_variants(c, models, current)]
            fits = map_fits(joint_variant, tasks, models)
            refitted = {
                c.effect: pick_joint(
                    c,
                    models,
                    current,
                    [f for (t, _, _), f in zip(tasks, fits, strict=True) if t is c],
                )
                for c in todo
            }
            results = [refitted.get(c.effect, c) for c in results]
            results.sort(key=lambda c: -c.delta_ic)
        if step == 0:
            ranked = results
        steps.append(
            {"step": step + 1, "ranked": [(c.effect, c.delta_ic, c.joint) for c in results]}
        )
        if max_effects == 0 or not results or results[0].delta_ic <= threshold:
            break
        best = results[0]
        named.append(best.effect)
        current = best.fit
        # the next step tries only what passed this one: an effect that improves nothing
        # alone (its screen from the same nuisances) is not tried on top (docs/calibration.md)
        remaining = [c.effect for c in results if c.delta_ic > threshold and c is not best]
        if len(named) >= max_effects:
            break
    if named:  # SST: the named effects' values and errors at the fitted covariance
        current = refine_sst(models, current)
        first = next(c for c in ranked if c.effect == named[0])
        fit0 = current if len(named) == 1 else refine_sst(models, first.fit)
        params, errors = _report_params(first.effect, fit0, 0)
        ranked = [
            dataclasses.replace(c, fit=fit0, params=params, param_errors=errors)
            if c is first
            else c
            for c in ranked
        ]
    gain = (
        held_out_gain(models, holdout, base, current)
        if folds and len(models) > 1
        else {
            "held_out_baseline": None,
            "held_out_extended": None,
            "relative_gain": None,
            "range_bias_m": {"measured": [], "baseline": [], "extended": []},
        }
    )
    tick(1)
    return CalibrationResult(
        baseline=base,
        baseline_gof=base_gof,
        structure=structure,
        candidates=tuple(ranked),
        named=tuple(named),
        extended=current,
        gain=gain,
        threshold=threshold,
        steps=tuple(steps),
        detection=tuple(detection),
    )


# ----------------------------------------------------------------------------- config out
def calibrated_overrides(
    measurement: Measurement, f: Fit
) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Config sections of the extended model: the named effects and the three nuisances.

    ``s_sig`` -> ``laser.avg_power_w = P s_sig`` (the one key scaling laser light
    alone); ``s_bg`` -> ``instrument.background_scale`` (believed value times ``s_bg``);
    ``t_off`` -> ``instrument.time_offset_s`` (believed value plus ``t_off``); the
    effects' keys from :func:`effect_overrides` (stray light at the calibrated power,
    so its photons per cycle stay as fitted). The second element lists what the config
    cannot carry (nothing since the two instrument keys exist; kept for the report).
    """
    believed = measurement.instrument_config()
    power = float(believed.laser.avg_power_w) * f.nuisance["s_sig"]
    inst = believed.instrument
    out: dict[str, dict[str, Any]] = {
        "laser": {"avg_power_w": power},
        "instrument": {
            "background_scale": float(inst.background_scale) * f.nuisance["s_bg"],
            "time_offset_s": float(inst.time_offset_s) + f.nuisance["t_off"],
        },
    }
    calibrated = believed.replace("laser", avg_power_w=power)
    for name, values in f.effects:
        for section, keys in effect_overrides(name, values, calibrated, 1.0).items():
            out.setdefault(section, {}).update(keys)
    return out, []


def calibrated_toml(measurement: Measurement, f: Fit) -> str:
    """``calibrated.toml``: the preset line, the believed sections, then the fitted keys.

    A ``--config`` file whose ``preset = "..."`` line names the base preset
    (``spadscan.config.load_config``), so ``spadscan scan --config calibrated.toml``
    runs on the calibrated instrument.
    """
    import tomllib

    from spadscan.measurement import toml_dumps

    raw = tomllib.loads(measurement.config_toml)
    preset = str(raw.pop("preset", "lab"))
    over, notes = calibrated_overrides(measurement, f)
    merged = copy.deepcopy(raw)
    for section, keys in over.items():
        merged.setdefault(section, {}).update(keys)
    head = [
        "# written by spadscan calibrate: the believed instrument, the named effects, the",
        "# fitted signal-efficiency scale as laser.avg_power_w, the background scale and the",
        "# time offset as instrument.background_scale and instrument.time_offset_s",
        *[f"# {n}" for n in notes],
        "",
    ]
    return "\n".join(head) + toml_dumps(merged, top={"preset": preset})


def predict(measurement: Measurement, models: Sequence[RunModel]) -> dict[str, Any]:
    """Every run's expected histogram under the given config, nothing refitted (issue 12 JSON).

    On one BLAS thread (``calibrate_fit.one_blas_thread``).
    """
    from spadscan.calibrate_fit import one_blas_thread

    with one_blas_thread():
        return _predict(models)


def _predict(models: Sequence[RunModel]) -> dict[str, Any]:
    nuis = dict(_NUISANCE_START)
    runs, total, dof = [], 0.0, 0
    fake = Fit((), nuis, dict(nuis), dict.fromkeys(nuis, 0.0), 0.0, {}, 0, True, 0)
    g = gof(models, fake)
    for m in models:
        mu = m.expected(nuis)
        r = g["per_run"][m.run.name]
        truth = float(m.run.distance_m or 0.0)
        runs.append(
            {
                "name": m.run.name,
                "statistic": r["statistic"],
                "dof": r["dof"],
                "p_value": r["p_value"],
                "peak_bin_measured": int(np.argmax(m.counts)),
                "peak_bin_predicted": int(np.argmax(mu)),
                "range_bias_m": _range_m(m, mu) - _range_m(m, m.counts) if truth >= 0 else None,
            }
        )
        total += r["statistic"]
        dof += r["dof"]
    from spadscan.calibrate_scene import group_predictions

    return group_predictions(  # several macro-pixels: per-macro-pixel lists (issue 12)
        {
            "runs": runs,
            "total": {
                "statistic": total,
                "dof": dof,
                "p_value": float(stats.chi2.sf(total, max(dof, 1))),
            },
        }
    )


def with_configs(measurement: Measurement, paths: Sequence[str]) -> Measurement:
    """The measurement with ``--config`` files layered over its ``/instrument`` (a later key wins).

    The file's ``preset`` line stays; each config file's sections update the instrument's
    (``calibrated.toml`` repeats the believed sections, so it may be given alone).
    """
    import tomllib
    from pathlib import Path

    from spadscan.measurement import toml_dumps

    raw = tomllib.loads(measurement.config_toml)
    preset = raw.pop("preset", None)
    for p in paths:
        try:
            layer = tomllib.loads(Path(p).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"--config {p}: {exc}") from None
        named = layer.pop("preset", None)
        if named is not None and named != preset:
            raise ConfigError(
                f"--config {p}: preset = {named!r}, but the file's instrument is preset {preset!r}"
            )
        for section, keys in layer.items():
            if not isinstance(keys, dict):
                raise ConfigError(f"--config {p}: top-level key {section!r}: only [sections]")
            raw.setdefault(section, {}).update(keys)
    text = toml_dumps(raw, top={"preset": preset} if preset else None)
    new = dataclasses.replace(measurement, config_toml=text)
    try:
        new.instrument_config()
    except ConfigError as exc:
        raise ConfigError(f"--config {', '.join(paths)}: {exc}") from None
    return new
