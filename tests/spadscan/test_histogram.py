"""``spadscan.histogram``: the composition of issue 4 against closed forms and the paper's claims.

One optical response (lab preset, white 0.99 Lambertian plane at 3 m) is traced
once per module and reused: it does not depend on the laser power, the
ambient irradiance or the SPAD and TDC settings, which is all these tests
change. Every tolerance is either the issue's number with a check that the
Monte-Carlo error (k = 4 sigma from the counts) lies well inside it, or
k sigma plus a stated bound of a model effect that the closed form leaves out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

import detector
import tdc
from spadbase.errors import ConfigError, ParameterError
from spadscan.config import Config, load_config, resolve_config
from spadscan.histogram import (
    HistogramResult,
    check_histogram_inputs,
    laser_power_for_signal,
    run_histogram,
    trace_plane_response,
)

K_SIGMA = 4.0
RAYS = 50_000
TEN_KLUX_W_M2 = 1.96  # the paper's 10 klux in 830-850 nm (docs/architecture.md, Baseline physics)
NO_CROSSTALK = (
    "spad.crosstalk_h=0.0",
    "spad.crosstalk_v=0.0",
    "spad.crosstalk_d=0.0",
    "spad.afterpulse_prob=0.0",
)


def _config(*sets: str) -> Config:
    return resolve_config(load_config("lab", None, [f"numerics.rays={RAYS}", *sets]))


@pytest.fixture(scope="module")
def response():
    """The lab preset's white target at 3 m, traced once for the whole module."""
    return trace_plane_response(_config(), rng=np.random.default_rng(20240604))


def _run(response, *sets: str, power_for_photons: float | None = None, **kw) -> HistogramResult:
    cfg = _config(*sets)
    if power_for_photons is not None:
        power = laser_power_for_signal(cfg, response, power_for_photons)
        cfg = _config(*sets, f"laser.avg_power_w={power!r}")
    return run_histogram(cfg, response=response, **kw)


def _cmm_sigma_m(result: HistogramResult, name: str) -> float:
    r"""Standard error of one CMM range from the histogram's own counts [m].

    Linearised centroid error over the CMM window of :math:`n_w` bins around
    the estimate, in avalanche units :math:`a_k = c_k / (L/b)`:
    :math:`\sigma_t^2 = \sum_k a_k (t_k - \hat t)^2 / S^2` (Poisson counts,
    background included; S the net signal avalanches). For the SST level sum
    each avalanche adds a whole box of :math:`L/b` bins whose centroid is
    exact, so this over-estimates its error by the box variance: conservative.
    """
    h, d, k = result.histograms[name], result.depth[name], result.macro_pixel
    a = h.counts[k] / h.counts_per_event
    t_c = float(d.time_s[k]) + h.offset_s
    half = 0.5 * (result.config.tdc.depth_window_s + max(h.accept_width_s - h.bin_s, 0.0))
    sel = np.abs(h.bin_centres_s - t_c) <= half
    s = float(d.intensity[k]) * h.n_cycles
    var_t = float(np.sum(a[sel] * (h.bin_centres_s[sel] - t_c) ** 2)) / s**2
    return tdc.C_M_S * math.sqrt(var_t) / 2.0


def _error_m(result: HistogramResult, name: str) -> float:
    return float(result.depth[name].range_m[result.macro_pixel]) - result.truth_range_m


# ----------------------------------------------------------------------------- laser off
def test_run_histogram_laser_off_first_photon_decays_as_coates(response) -> None:
    """Coates: past the recharge, the first-photon hazard per bin is 16 b bin_s (3 % on the rate).

    With the laser off and the 10 klux ambient on, the OR of 16 SPADs sees a
    Poisson stream of rate 16 b (b the detected background + dark per SPAD at
    full bias), so E[c_k] = N_k (1 - exp(-16 b bin_s)) with N_k the cycles
    still without a count: a geometric decay. The pooled hazard
    h = sum c_k / sum N_k over bins from t0 is its maximum-likelihood
    estimate, with variance h (1 - h) / sum N_k. Crosstalk is prompt and
    afterpulses follow an avalanche, so neither moves the *first* edge.

    The preset's passive SPADs are not at full bias right after an avalanche:
    a SPAD that fired before the cycle started recharges with tau_r, and its
    relative hazard deficit at t is at most b tau_r exp(-t/tau_r) (the
    density of its last avalanche is at most b), plus b t_d exp(-(t - t_d)/
    tau_r) for one re-triggered while still high. That bound at t0 is added to
    the statistical tolerance.
    """
    res = _run(
        response,
        f"ambient.irradiance_w_m2={TEN_KLUX_W_M2}",
        "laser.avg_power_w=0.0",
        architecture="first_photon",
        n_cycles=300_000,
        seed=11,
    )
    spad = res.config.spad
    b = res.background_cps_per_spad
    assert res.signal_photons_per_cycle == 0.0 and b > 1e5  # ambient on, laser off
    h = res.histograms["first_photon"]
    counts = h.counts[res.macro_pixel].astype(np.float64)
    armed = h.n_cycles - (np.cumsum(counts) - counts)
    t0 = spad.dead_time_s + 2.0 * spad.recharge_tau_s
    k0 = math.ceil(t0 / h.bin_s)
    hazard = counts[k0:].sum() / armed[k0:].sum()
    lam = -math.log1p(-hazard)
    lam_sigma = math.sqrt(hazard * (1.0 - hazard) / armed[k0:].sum()) / (1.0 - hazard)
    expected = 16 * b * h.bin_s
    tau_r, t_d = spad.recharge_tau_s, spad.dead_time_s
    recharge_bound = b * tau_r * math.exp(-t0 / tau_r) + b * t_d * math.exp(-(t0 - t_d) / tau_r)
    tol = K_SIGMA * lam_sigma / expected + recharge_bound
    assert tol < 0.03  # the run can show the 3 % of the issue
    assert abs(lam / expected - 1.0) < tol
    # the shape is geometric: chi-square of the counts against Coates' histogram with the
    # fitted hazard from bin k0 on (one fitted parameter)
    rest = counts[k0:]
    expected_counts = tdc.coates_expected_histogram(np.full(rest.size, lam), int(armed[k0]))
    chi2 = float(np.sum((rest - expected_counts) ** 2 / expected_counts))
    assert chi2 < stats.chi2.isf(1e-4, rest.size - 1)


def test_run_histogram_laser_off_sst_level_is_16_m_w(response) -> None:
    """The mean SST level per bin per cycle is 16 m w (2 %), m from the dead-time model.

    m is the configured model's steady-state count rate
    (``detector.get_dead_time_model(...).count_rate``) of each SPAD's detected
    background + dark rate and w the output pulse width. The closed form
    counts primary avalanches only, so crosstalk and afterpulsing are switched
    off here (with them on, the level rises by their ~8 %). Error: each
    output pulse adds w / bin_s to the level sum and pulses are at most
    Poisson (dead time makes them sub-Poisson), so the relative error is at
    most 1 / sqrt(pulses). The passive model lengthens a pulse when it
    re-triggers before t_d (probability 1 - exp(-H(t_d)),
    H(t_d) = b (t_d - tau_r (1 - exp(-t_d / tau_r)))), by less than a pulse
    width per re-trigger: that relative bound is added.
    """
    res = _run(
        response,
        f"ambient.irradiance_w_m2={TEN_KLUX_W_M2}",
        "laser.avg_power_w=0.0",
        *NO_CROSSTALK,
        architecture="sst",
        n_cycles=100_000,
        seed=12,
    )
    spad = res.config.spad
    model = detector.get_dead_time_model(spad.dead_time_model)
    m = np.asarray(model.count_rate(res.background_cps, spad), dtype=np.float64)
    w = spad.output_pulse_width_s()
    expected = float(m.sum()) * w  # = 16 m w, m the mean over the macro-pixel's SPADs
    assert m.size == 16
    h = res.histograms["sst"]
    level = h.counts[res.macro_pixel].astype(np.float64)
    mean_level = level.mean() / h.n_cycles
    pulses = level.sum() / (w / h.bin_s)
    b = float(res.background_cps.max())
    tau_r, t_d = spad.recharge_tau_s, spad.dead_time_s
    hazard_td = b * (t_d - tau_r * (1.0 - math.exp(-t_d / tau_r)))
    lengthening = -math.expm1(-hazard_td) / math.exp(-hazard_td) if model.name == "passive" else 0
    tol = K_SIGMA / math.sqrt(pulses) + lengthening
    assert tol < 0.02
    assert abs(mean_level / expected - 1.0) < tol
    # and through tdc's own analytic companion (4-bit saturation included)
    assert tdc.sst_background_level(m.mean(), w, 16, bits=res.config.tdc.sst_bits) == (
        pytest.approx(expected, rel=1e-6)
    )


# ----------------------------------------------------------------------------- signal
def test_laser_power_for_signal_gives_the_requested_photons(response) -> None:
    cfg = _config()
    power = laser_power_for_signal(cfg, response, 1.0)
    # mu = eta N p with N = P / f / (h c / lambda): P = f (h c / lambda) / (eta p)
    p = float(response.power_ratio_per_macro_pixel()[0])
    lam = cfg.laser.wavelength_m
    assert power == pytest.approx(
        cfg.laser.rep_rate_hz
        * 6.62607015e-34
        * 299792458.0
        / lam
        / (cfg.spad.pdp * cfg.spad.fill_factor * p),
        rel=1e-12,
    )
    res = _run(response, power_for_photons=1.0, n_cycles=10, architecture="sst")
    assert res.signal_photons_per_cycle == pytest.approx(1.0, rel=1e-9)
    assert res.config.laser.avg_power_w == power
    assert laser_power_for_signal(cfg, response, 0.0) == 0.0


def test_one_photon_dark_sst_within_3_cm(response) -> None:
    """Lab preset, white 0.99 at 3 m, dark, 10 000 cycles, ~1 detected photon per cycle."""
    res = _run(response, power_for_photons=1.0, n_cycles=10_000, seed=21)
    assert res.config.ambient.irradiance_w_m2 == 0.0
    assert res.truth_range_m == pytest.approx(3.0, abs=1e-9)
    sst = res.depth["sst"]
    assert bool(sst.valid[0])
    sigma = _cmm_sigma_m(res, "sst")
    assert K_SIGMA * sigma < 0.03
    assert abs(_error_m(res, "sst")) < 0.03
    # the intensity is the detected signal per cycle, minus what the dead time took
    assert 0.9 < float(sst.intensity[0]) < 1.1 + K_SIGMA * 0.01


def test_twenty_photons_first_photon_pulled_early_more_than_sst(response) -> None:
    """Pile-up: at ~20 photons/cycle the OR-combined first photon comes early, SST much less."""
    res = _run(
        response,
        power_for_photons=20.0,
        n_cycles=10_000,
        seed=22,
        architecture=("first_photon", "sst"),
    )
    fp, sst = _error_m(res, "first_photon"), _error_m(res, "sst")
    s_fp, s_sst = _cmm_sigma_m(res, "first_photon"), _cmm_sigma_m(res, "sst")
    assert res.depth["first_photon"].valid[0] and res.depth["sst"].valid[0]
    assert fp < -K_SIGMA * s_fp  # pulled early
    assert fp < sst - K_SIGMA * math.hypot(s_fp, s_sst)  # more than the SST
    # the first of Poisson(20) Gaussian arrivals (tdc's analytic companion) is early by
    # ~3 ns = ~47 cm; the SST's 16 SPADs each see the first of ~20/16 (docs/tdc.md)
    sigma_p = res.config.laser.pulse_fwhm_s / (2.0 * math.sqrt(2.0 * math.log(2.0)))
    shift_20 = tdc.C_M_S * tdc.first_arrival_mean_shift(20.0, sigma_p) / 2.0
    shift_per_spad = tdc.C_M_S * tdc.first_arrival_mean_shift(20.0 / 16, sigma_p) / 2.0
    assert fp < 0.5 * shift_20 < shift_per_spad < 0


def test_ten_klux_sst_within_5_cm_first_photon_worse(response) -> None:
    """The one-photon target at 1.96 W/m^2: SST within 5 cm, first_photon worse or nothing."""
    res = _run(
        response,
        f"ambient.irradiance_w_m2={TEN_KLUX_W_M2}",
        power_for_photons=1.0,
        n_cycles=10_000,
        seed=23,
    )
    assert res.background_cps_per_spad > 1e6  # ~1.3 MHz per SPAD through the lab receiver
    sst = _error_m(res, "sst")
    s_sst = _cmm_sigma_m(res, "sst")
    assert res.depth["sst"].valid[0]
    assert K_SIGMA * s_sst < 0.05
    assert abs(sst) < 0.05
    if res.depth["first_photon"].valid[0]:
        fp = _error_m(res, "first_photon")
        s_fp = _cmm_sigma_m(res, "first_photon")
        assert abs(fp) > abs(sst) + K_SIGMA * math.hypot(s_fp, s_sst)


# ----------------------------------------------------------------------------- composition
def _first_photon_by_hand(events: detector.Events, bin_s: float, window_s: float) -> np.ndarray:
    """First SPAD-output rising edge of every cycle in [0, window), binned: from the definition."""
    d = events.data
    t_abs = d["cycle"] * events.period_s + d["t_s"]
    # a SPAD's output is the union of its pulses: an avalanche while it is still
    # high (jitter can make two pulses overlap) makes no new rising edge
    order = np.lexsort((t_abs, d["spad"]))
    edge = np.zeros(len(d), dtype=bool)
    last_spad, high_until = -1, -np.inf
    for i in order:
        if d["spad"][i] != last_spad:
            last_spad, high_until = d["spad"][i], -np.inf
        edge[i] = t_abs[i] >= high_until
        high_until = max(high_until, t_abs[i] + d["pulse_width_s"][i])
    d, t_abs = d[edge], t_abs[edge]
    cycle = np.floor(t_abs / events.period_s).astype(np.int64)  # jitter may cross a border
    t = t_abs - cycle * events.period_s
    keep = (t >= 0) & (t < window_s) & (cycle >= 0) & (cycle < events.n_cycles)
    cycle, t = cycle[keep], t[keep]
    order = np.lexsort((t, cycle))
    cycle, t = cycle[order], t[order]
    first = np.ones(cycle.size, dtype=bool)
    first[1:] = cycle[1:] != cycle[:-1]
    n_bins = round(window_s / bin_s)
    return np.bincount(np.floor(t[first] / bin_s).astype(np.int64), minlength=n_bins)


def test_same_avalanches_feed_every_architecture(response) -> None:
    """One stream of avalanches, handed chunk by chunk to all four architectures.

    Proof by counts: (1) each architecture run alone on the kept events gives
    its histogram of the run bit for bit; (2) the first-photon histogram made
    by hand from those events (first edge per cycle) is the run's; (3) the
    avalanches by cause add up to the kept events.
    """
    res = _run(
        response,
        f"ambient.irradiance_w_m2={TEN_KLUX_W_M2}",
        power_for_photons=2.0,
        n_cycles=3000,
        seed=24,
        keep_events=True,
    )
    events = res.events
    assert events is not None and events.n_cycles == 3000
    assert sum(res.counts_by_cause.values()) == len(events) == res.stats.n_events
    assert res.counts_by_cause == events.counts_by_cause()
    assert res.counts_by_cause["signal"] > 1000 and res.counts_by_cause["background"] > 1000
    for name in tdc.ARCHITECTURES:
        alone = tdc.ARCHITECTURES[name](events, tdc.architecture_params(name, res.config.tdc))
        np.testing.assert_array_equal(alone.counts, res.histograms[name].counts, err_msg=name)
    by_hand = _first_photon_by_hand(events, res.config.tdc.bin_s, res.config.tdc.window_s)
    np.testing.assert_array_equal(by_hand, res.histograms["first_photon"].counts[0])


def test_run_histogram_is_reproducible_per_seed(response) -> None:
    a = _run(response, power_for_photons=1.0, n_cycles=500, seed=5, architecture="sst")
    b = _run(response, power_for_photons=1.0, n_cycles=500, seed=5, architecture="sst")
    c = _run(response, power_for_photons=1.0, n_cycles=500, seed=6, architecture="sst")
    np.testing.assert_array_equal(a.histograms["sst"].counts, b.histograms["sst"].counts)
    assert not np.array_equal(a.histograms["sst"].counts, c.histograms["sst"].counts)
    assert a.architectures == ("sst",) and set(a.to_dict()["architectures"]) == {"sst"}


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("sets", "architecture", "needles"),
    [
        ((), "nope", ("--architecture", "sst")),
        (("laser.rep_rate_hz=20e6",), "all", ("tdc.window_s", "laser.rep_rate_hz")),
        (("target.distance_m=12.5",), "all", ("target.distance_m", "--distance-m", "tdc.window_s")),
        # a line the lab instrument cannot hold: galvos, one macro-pixel, no fan
        (('scan.pattern="line"',), "all", ("scan.pattern", "galvo.enabled")),
        (
            ('scan.pattern="line"', "galvo.enabled=false"),
            "all",
            ("scan.pattern", "receiver.sensor_rows"),
        ),
    ],
)
def test_check_histogram_inputs_names_the_key(sets, architecture, needles) -> None:
    with pytest.raises(ConfigError) as exc:
        check_histogram_inputs(_config(*sets), architecture)
    assert all(n in str(exc.value) for n in needles)


def test_check_histogram_inputs_warns_when_the_return_is_cut() -> None:
    with pytest.warns(UserWarning, match="past the end"):
        check_histogram_inputs(_config("target.distance_m=11.5"))
    with pytest.raises(ParameterError, match="--cycles"):
        check_histogram_inputs(_config(), n_cycles=0)


def test_automotive_plane_is_lit_by_the_line_and_follows_its_range_equation(
    line_range_equation,
) -> None:
    """``scan.pattern = "line"``: the traced plane sees the scan's line laser, not a spot.

    Each macro-pixel row gets its share of the line (``line_range_equation`` in
    tests/conftest.py) within 4 standard errors of its own Monte-Carlo error;
    the spot beam would put the whole return on the middle rows (16x more).
    """
    from spadscan.build import instrument_from_config

    distance_m, rho = 20.0, 0.5
    cfg = resolve_config(
        load_config(
            "automotive",
            None,
            [
                "numerics.rays=200000",
                f"target.distance_m={distance_m}",
                f"target.reflectivity={rho}",
            ],
        )
    )
    assert cfg.scan.pattern == "line"
    resp = trace_plane_response(cfg, rng=np.random.default_rng(11))
    expected = line_range_equation(
        instrument_from_config(cfg), rho, distance_m, np.tan(cfg.laser.fan_angle_rad / 2)
    )
    got = resp.power_ratio_per_macro_pixel()
    z = (got - expected) / resp.signal_std_error
    assert np.all(np.abs(z) < K_SIGMA), z
    assert np.all(resp.signal_std_error < 0.05 * expected)  # resolves a 20 % error per row


def test_a_line_scan_reports_the_row_on_the_beam_axis_not_the_noisiest() -> None:
    """Under the line every row is lit alike: the reported row is the one beside the axis.

    The largest of 30 noisy row estimates would be biased high by tens of per cent.
    """
    from spadscan.build import instrument_from_config
    from spadscan.histogram import reported_macro_pixel

    cfg = resolve_config(load_config("automotive"))
    resp = trace_plane_response(cfg, rng=np.random.default_rng(3))
    k = reported_macro_pixel(cfg, resp)
    instrument = instrument_from_config(cfg)
    _o, d = instrument.macro_centre_rays
    off_axis = np.arccos(np.clip(d @ instrument.beam.direction, -1, 1))
    row_rad = math.radians(cfg.scan.res_y_deg)
    assert off_axis[k] == pytest.approx(0.5 * row_rad, rel=0.05)  # one of the middle two
    assert k == int(np.argmin(np.round(off_axis, 12)))
    # under a spot (no line) the row receiving most power is reported
    spot = resolve_config(load_config("automotive", None, ["scan.pattern=raster"]))
    spot_resp = trace_plane_response(spot, rng=np.random.default_rng(4))
    ratio = spot_resp.power_ratio_per_macro_pixel()
    assert reported_macro_pixel(spot, spot_resp) == int(np.argmax(ratio))
    assert ratio.max() > 5 * np.median(ratio)


@pytest.mark.parametrize(
    ("sets", "needle"),
    [
        (("laser.fan_angle_rad=0.0",), "laser.fan_angle_rad"),
        (("receiver.sensor_rows=4",), "receiver.sensor_rows"),
        (("receiver.sensor_cols=8",), "receiver.sensor_rows"),
    ],
)
def test_an_automotive_line_the_receiver_cannot_hold_is_refused(sets, needle) -> None:
    cfg = resolve_config(load_config("automotive", None, list(sets)))
    with pytest.raises(ConfigError, match=needle):
        check_histogram_inputs(cfg)


# ----------------------------------------------------------------------------- SPADs simulated
AUTOMOTIVE_SETS = (
    "numerics.rays=3000",
    f"ambient.irradiance_w_m2={TEN_KLUX_W_M2}",
    "laser.avg_power_w=0.3",
    "target.distance_m=15",
)


@pytest.fixture(scope="module")
def automotive():
    """The automotive column at 10 klux against a plane at 15 m, traced once."""
    cfg = resolve_config(load_config("automotive", None, list(AUTOMOTIVE_SETS)))
    return cfg, trace_plane_response(cfg, rng=np.random.default_rng(5))


def _macro_statistics(result: HistogramResult) -> np.ndarray:
    """What one run reports of its macro-pixel, as numbers to compare between two runs.

    Per architecture: its histogram in 16 equal groups of bins and the bins
    within 2 ns of the return (the peak); then the avalanches of the
    macro-pixel's 16 SPADs by cause, and those of its outer SPAD rows (the
    ones a neighbour outside the macro-pixel sends crosstalk into).
    """
    k = result.macro_pixel
    out: list[float] = []
    for name in result.architectures:
        h = result.histograms[name]
        c = h.counts[k].astype(np.float64)
        out += [g.sum() for g in np.array_split(c, 16)]
        t = 2.0 * result.truth_range_m / tdc.C_M_S + h.offset_s
        out.append(c[np.abs(h.bin_centres_s - t) <= 2e-9].sum())
    events = result.events
    assert events is not None
    layout = result.flux.layout
    spad = events.data["spad"]
    mine = layout.macro_of_spad[spad] == k
    row = layout.spad_rc[spad, 0] % layout.macro_size
    edge = mine & ((row == 0) | (row == layout.macro_size - 1))
    for cause in detector.Cause:
        is_cause = events.data["cause"] == cause
        out += [float(np.sum(mine & is_cause)), float(np.sum(edge & is_cause))]
    return np.asarray(out)


def _repeats(cfg, response, spads: str, n: int, cycles: int, first_seed: int) -> np.ndarray:
    return np.array(
        [
            _macro_statistics(
                run_histogram(
                    cfg,
                    n_cycles=cycles,
                    seed=first_seed + i,
                    response=response,
                    spads=spads,
                    keep_events=True,
                )  # fmt: skip
            )
            for i in range(n)
        ]
    )


def _z(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Difference of the means of two sets of independent repeats over its standard error."""
    se = np.sqrt(a.var(axis=0, ddof=1) / len(a) + b.var(axis=0, ddof=1) / len(b))
    diff = a.mean(axis=0) - b.mean(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(se > 0, diff / np.where(se > 0, se, 1.0), np.where(diff == 0, 0.0, np.inf))


def test_the_macro_pixel_and_its_halo_report_what_the_whole_array_reports(
    automotive, monkeypatch
) -> None:
    """``spads="macro_pixel"`` (48 of 480 SPADs) against the whole array, in distribution.

    40 independent runs of 400 cycles each way; every reported number of the
    macro-pixel (each architecture's histogram in groups and at the peak, the
    avalanches by cause, those of the outer rows) agrees within K_SIGMA
    standard errors of the two means. The test can fail: without the halo
    (HALO_MACRO_PIXELS = 0) the crosstalk that the neighbouring rows send into
    the macro-pixel's outer rows is missing, ~25 % of theirs, and the same
    comparison rejects it by far.
    """
    import spadscan.histogram as H

    cfg, response = automotive
    n, cycles = 40, 400
    sub = _repeats(cfg, response, "macro_pixel", n, cycles, 1000)
    full = _repeats(cfg, response, "array", n, cycles, 2000)
    z = _z(sub, full)
    assert np.all(np.abs(z) < K_SIGMA), z
    crosstalk = 2 * int(detector.Cause.CROSSTALK)  # the macro-pixel's crosstalk avalanches
    offset = len(z) - 2 * len(detector.Cause)
    assert full[:, offset + crosstalk].mean() > 500  # enough to see a 10 % change
    assert full[:, offset + 2 * int(detector.Cause.SIGNAL)].mean() > 100  # the return is there
    monkeypatch.setattr(H, "HALO_MACRO_PIXELS", 0)
    cut = _repeats(cfg, response, "macro_pixel", 10, cycles, 3000)
    z_cut = _z(cut, full)
    assert z_cut[offset + crosstalk + 1] < -3 * K_SIGMA, z_cut  # the outer rows' crosstalk


def test_the_halo_loses_less_than_a_millionth_of_the_crosstalk(automotive) -> None:
    r"""The crosstalk a whole array sends into the macro-pixel that its halo does not.

    Linear cascade of armed SPADs (``detector.expected_crosstalk_counts``'s
    model): with :math:`r` the primary avalanche rates (detected signal,
    background and dark) and :math:`P` the crosstalk matrix, the crosstalk
    rate is :math:`x = (I - P^T)^{-1} P^T r`; restricting :math:`P` and
    :math:`r` to the simulated block drops every path through a SPAD outside
    it. The halo of one macro-pixel drops :math:`O(p^5)` of the macro-pixel's
    avalanches; none at all drops ~1 %.
    """
    from spadscan.chain import flux_from_response
    from spadscan.histogram import (
        detected_background_cps,
        detected_signal_photons_per_spad,
        reported_macro_pixel,
        simulation_window,
    )

    cfg, response = automotive
    flux = flux_from_response(response, cfg)
    k = reported_macro_pixel(cfg, response)
    layout = flux.layout
    r = detected_background_cps(flux, cfg) + detected_signal_photons_per_spad(flux, cfg) * (
        cfg.laser.rep_rate_hz
    )
    p = detector.crosstalk_matrix(layout, cfg.spad)
    mine = layout.macro_of_spad == k

    def crosstalk(keep: np.ndarray) -> float:
        pk = p * keep[:, None] * keep[None, :]
        x = np.linalg.solve(np.eye(layout.n_spad) - pk.T, pk.T @ (r * keep))
        return float(x[mine].sum())

    every = crosstalk(np.ones(layout.n_spad, dtype=bool))
    total = float(r[mine].sum()) + every
    losses = []
    for halo in (1, 0):
        w = simulation_window(flux, cfg.spad, k, halo)
        assert w is not None
        keep = np.zeros(layout.n_spad, dtype=bool)
        keep[w.spads] = True
        losses.append((every - crosstalk(keep)) / total)
    assert 0.0 <= losses[0] < 1e-6, losses
    assert losses[1] > 5e-3, losses  # without the halo: the outer rows' crosstalk


def test_a_block_keeps_each_spads_rates_and_per_spad_values(automotive) -> None:
    """The block's flux (row form), DCR map and relative-PDP map are the array's, sliced."""
    from spadscan.chain import flux_from_response
    from spadscan.histogram import simulation_window

    base, response = automotive
    n = base.receiver.sensor_rows * base.receiver.sensor_cols
    dcr = tuple(float(v) for v in 50.0 + np.arange(n))
    rel = tuple(float(v) for v in 0.5 + 0.001 * np.arange(n))
    cfg = resolve_config(
        load_config(
            "automotive",
            None,
            [*AUTOMOTIVE_SETS, f"spad.dcr_cps={list(dcr)}", f"spad.pdp_relative={list(rel)}"],
        )
    )
    flux = flux_from_response(response, cfg)
    assert flux.row_spad is not None  # the automotive line gives the row form
    for k, macros in ((14, [13, 14, 15]), (0, [0, 1]), (29, [28, 29])):
        w = simulation_window(flux, cfg.spad, k)
        assert w is not None and w.macro_pixels.tolist() == macros
        assert w.macro_pixels[w.macro_pixel] == k
        np.testing.assert_array_equal(w.spad.dcr_per_spad(w.spads.size), np.asarray(dcr)[w.spads])
        np.testing.assert_array_equal(
            detector.effects.photon_gain(w.spad, w.spads.size), np.asarray(rel)[w.spads]
        )
        np.testing.assert_array_equal(w.flux.background_rate_cps, flux.background_rate_cps[w.spads])
        np.testing.assert_array_equal(
            w.flux.signal_photons_per_cycle(), flux.signal_photons_per_cycle()[w.spads]
        )
        keep = np.isin(flux.row_spad, w.spads)  # every row of the block's SPADs, as it was
        assert w.flux.row_spad is not None
        np.testing.assert_array_equal(w.spads[w.flux.row_spad], flux.row_spad[keep])
        np.testing.assert_array_equal(w.flux.signal_rate_cps, flux.signal_rate_cps[keep])
        np.testing.assert_array_equal(w.flux.t0_s, np.asarray(flux.t0_s)[keep])
    # a run on the block names the whole array's macro-pixel, and only its row is filled
    res = run_histogram(cfg, n_cycles=50, seed=1, response=response, keep_events=True)
    assert res.simulated_spads.tolist() == list(range(13 * 16, 16 * 16))
    assert res.events is not None and set(np.unique(res.events.data["spad"])) <= set(
        res.simulated_spads.tolist()
    )
    for name in res.architectures:
        counts = res.histograms[name].counts
        assert counts.shape[0] == 30 and counts[res.macro_pixel].sum() > 0
        assert not np.delete(counts, res.macro_pixel, axis=0).any()
        assert not np.delete(res.depth[name].valid, res.macro_pixel).any()


def test_an_array_the_block_covers_is_simulated_whole_bit_for_bit(response) -> None:
    """The lab's one macro-pixel: ``spads="macro_pixel"`` is the whole-array run itself."""
    a = _run(response, power_for_photons=1.0, n_cycles=300, seed=5)
    b = _run(response, power_for_photons=1.0, n_cycles=300, seed=5, spads="array")
    assert a.simulated_spads.size == b.simulated_spads.size == 16
    for name in a.architectures:
        np.testing.assert_array_equal(a.histograms[name].counts, b.histograms[name].counts)
    assert a.counts_by_cause == b.counts_by_cause
    with pytest.raises(ConfigError, match="spads"):
        _run(response, n_cycles=1, spads="some")
