"""Expected histograms (issue 11) against closed forms and the Monte-Carlo.

Tolerances come from the Monte-Carlo's own batch scatter (``expected.validation``)
or, for the closed forms, from the chain's discretisation (second order in the
step: measured 1e-9 .. 3e-5 relative for the count rates at 250 ps).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from detector.afterpulse import afterpulse_cascade, afterpulse_probability
from detector.dead_time import nonparalyzable_rate, paralyzable_rate, passive_rate
from detector.params import SpadParams
from expected import _kernels
from expected.architectures import BinGrid, expected_sst
from expected.histograms import expected_histograms
from expected.macro_pixel import solve_macro_pixel
from expected.spad_chain import chain_tables, solve_spad
from expected.validation import compare, gaussian_flux, monte_carlo_batches
from raycast.sensor import SensorLayout
from tdc.params import TdcParams

PERIOD = 1 / 12e6
LAYOUT = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)
TDC = TdcParams(bin_s=250e-12, window_s=80e-9, sst_bits=4)


def _spad(model: str, **kw: float) -> SpadParams:
    base = dict(
        pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9, dead_time_model=model,
        pulse_width_s=0.0, dcr_cps=65.0, afterpulse_prob=0.0, afterpulse_tau_s=20e-9,
        crosstalk_h=0.0, crosstalk_v=0.0, crosstalk_d=0.0, jitter_fwhm_s=0.0,
    )  # fmt: skip
    base.update(kw)
    return SpadParams(**base)


RATE_FORMULA = {
    "nonparalyzable": lambda n: nonparalyzable_rate(n, 10e-9),
    "paralyzable": lambda n: paralyzable_rate(n, 10e-9),
    "passive": lambda n: passive_rate(n, 10e-9, 0.5),
}


@pytest.mark.parametrize("model", sorted(RATE_FORMULA))
@pytest.mark.parametrize("rate", [1e5, 1.8e6, 1.8e7, 1e8])
def test_constant_light_count_rate_is_the_renewal_formula(model: str, rate: float) -> None:
    spad = _spad(model, pdp=1.0, fill_factor=1.0, dcr_cps=0.0)
    n = 333
    dt = PERIOD / n
    sol = solve_spad(np.full(n, rate * dt), chain_tables(spad, dt))
    m = sol.edge.sum() / PERIOD
    assert m / float(RATE_FORMULA[model](rate)) - 1 == pytest.approx(0.0, abs=2e-4)
    # stationary: the same in every step
    assert np.ptp(sol.edge) <= 1e-9 * sol.edge.mean()
    if model == "nonparalyzable":  # the output is high t_d after each edge
        assert sol.high.mean() == pytest.approx(m * 10e-9, rel=1e-6)


@pytest.mark.parametrize("model", ["paralyzable", "passive"])
def test_a_fixed_output_pulse_is_high_rate_times_width(model: str) -> None:
    """``pulse_width_s = w <= t_d`` (passive, paralyzable): the rising edges are those of
    ``w = 0`` (the renewal count rate), and no two pulses overlap, so the output is high
    the fraction ``m w`` of the time (``m`` the edge rate)."""
    spad = _spad(model, pdp=1.0, fill_factor=1.0, dcr_cps=0.0, pulse_width_s=4e-9)
    n, rate = 333, 1.8e7
    dt = PERIOD / n
    sol = solve_spad(np.full(n, rate * dt), chain_tables(spad, dt))
    m = sol.edge.sum() / PERIOD
    assert m / float(RATE_FORMULA[model](rate)) - 1 == pytest.approx(0.0, abs=2e-4)
    assert sol.high.mean() == pytest.approx(m * 4e-9, rel=1e-9)


@pytest.mark.parametrize("model", ["paralyzable", "passive"])
def test_a_pulse_longer_than_the_dead_time_is_refused(model: str) -> None:
    from spadbase.errors import ParameterError

    with pytest.raises(ParameterError, match="pulse_width_s"):
        chain_tables(_spad(model, pulse_width_s=12e-9), 250e-12)


def test_the_sst_covariance_of_a_fixed_output_pulse_is_refused() -> None:
    """Its mean is modelled (above, and against the Monte-Carlo); its SST level covariance
    is not (docs/expected.md, section 6): a one-line error naming the key."""
    from expected.noise import sst_level_covariance
    from spadbase.errors import ParameterError

    spad = _spad("passive", pulse_width_s=4e-9)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=5.0, delay_s=20e-9)
    sol = solve_macro_pixel(flux, spad)
    with pytest.raises(ParameterError, match="spad.pulse_width_s"):
        sst_level_covariance(sol, TDC, BinGrid.from_tdc(TDC), 1000)


def test_afterpulse_excess_is_the_cascade_of_detector_afterpulse() -> None:
    spad = _spad("nonparalyzable", pdp=1.0, fill_factor=1.0, dcr_cps=0.0,
                 afterpulse_prob=0.05, afterpulse_tau_s=50e-9)  # fmt: skip
    n, rate = 333, 1e5
    dt = PERIOD / n
    m = solve_spad(np.full(n, rate * dt), chain_tables(spad, dt)).edge.sum() / PERIOD
    excess = m / float(nonparalyzable_rate(rate, 10e-9)) - 1.0
    p1 = afterpulse_probability(10e-9, 0.05, 50e-9, avalanche_rate_cps=m)
    # first order in P_ap and in n t_d, n tau (both 5e-3 here)
    assert excess == pytest.approx(afterpulse_cascade(p1), rel=0.02)


@functools.cache
def _pending_traps_run() -> tuple[np.ndarray, np.ndarray, int]:
    # a trap lifetime longer than the period: most traps of one cycle's return are still
    # pending when the SPAD fires on the next one
    spad = _spad("nonparalyzable", afterpulse_prob=0.1, afterpulse_tau_s=100e-9)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=5.0, delay_s=20e-9,
                         weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    n = 3000
    mc = monte_carlo_batches(flux, spad, TDC, ["multi_event"], n_cycles=n, n_batches=20, seed=13)
    ex = expected_histograms(flux, spad, TDC, ["multi_event"])["multi_event"]
    return mc["multi_event"], ex, n


def test_traps_left_pending_by_a_later_avalanche_release_as_in_the_monte_carlo() -> None:
    """10 % afterpulsing with a 100 ns lifetime, 5 photons a cycle, dark: the afterpulse
    tail after the return against the Monte-Carlo. The chain alone holds only the last
    avalanche's trap; without ``spad_chain.pending_trap_carriers`` (main at 24ffd26)
    the tail after 30 ns is measured 20 % low here (663 against 827 +- 7 counts a
    batch) and chi2/dof 3.4, far outside both bounds; with it 838 and 1.09."""
    mc, ex, n = _pending_traps_run()
    c = compare(mc, ex, n, TDC.bin_s)
    assert c.chi2_dof < 1.6, c
    t = (np.arange(mc.shape[1]) + 0.5) * TDC.bin_s
    late = t > 30e-9  # the return is at 20 ns, 1.7 ns rms
    tot = mc[:, late].sum(axis=1)
    se = tot.std(ddof=1) / np.sqrt(tot.size)
    assert abs(tot.mean() - n * ex[late].sum()) < 4.0 * se, (tot.mean(), n * ex[late].sum(), se)


def test_poisson_binomial_matches_enumeration() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 1, 6)
    out = np.empty(7)
    _kernels.poisson_binomial(p, out)
    bits = (np.arange(64)[:, None] >> np.arange(6)) & 1
    prob = np.prod(np.where(bits, p, 1 - p), axis=1)
    ref = np.bincount(bits.sum(1), weights=prob, minlength=7)
    np.testing.assert_allclose(out, ref, atol=1e-15)
    mean, var = _kernels.saturated_sum_moments(p[None, :], 3)
    v = np.minimum(np.arange(7), 3)
    assert mean[0] == pytest.approx(np.sum(v * ref))
    assert var[0] == pytest.approx(np.sum(v * v * ref) - np.sum(v * ref) ** 2)


@pytest.mark.parametrize("k_need", [1, 2, 3])
def test_coincidence_crosstalk_correction_is_its_formula(k_need: int) -> None:
    """The kernel's leave-two-out Poisson-binomial (partial forward removals, from the top
    for q > 0.5) against the direct distribution of the other SPADs' windows."""

    def direct(q: np.ndarray) -> np.ndarray:
        d = np.zeros(q.size + 1)
        d[0] = 1.0
        for x in q:
            d[1:] = d[1:] * (1 - x) + d[:-1] * x
            d[0] *= 1 - x
        return d

    rng = np.random.default_rng(1)
    n, ns = 16, 40
    op, e = rng.uniform(0.0, 0.9, (n, ns)), rng.uniform(0.0, 0.01, (n, ns))
    pa, pb = np.array([0, 0, 3, 5]), np.array([1, 2, 0, 9])
    y, z = rng.uniform(0.0, 1e-3, (4, ns)), rng.uniform(0.0, 1e-3, (4, ns))
    rate, low = _kernels.coincidence_crosstalk(pa, pb, y, z, op, e, k_need)
    ref_r, ref_l = np.zeros(ns), np.zeros(ns)
    for k in range(ns):
        for m, (a, b) in enumerate(zip(pa, pb, strict=True)):
            d = direct(np.delete(op[:, k], [a, b]))

            def pk(i: int, d: np.ndarray = d) -> float:
                return float(d[i]) if 0 <= i < d.size else 0.0

            others = e[:, k].sum() - e[a, k] - e[b, k]
            ref_r[k] += y[m, k] * (1 - op[a, k]) * (pk(k_need - 2) - pk(k_need - 1))
            ref_r[k] += z[m, k] * others * (pk(k_need - 3) - 2 * pk(k_need - 2) + pk(k_need - 1))
            ref_l[k] += z[m, k] * (pk(k_need - 1) - pk(k_need - 2))
    np.testing.assert_allclose(rate, ref_r, rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(low, ref_l, rtol=1e-10, atol=1e-18)


def test_a_shifted_bin_grid_is_the_same_histogram_shifted() -> None:
    spad = _spad("passive", jitter_fwhm_s=150e-12)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=5.0, delay_s=20e-9,
                         background_cps=1.8e6)  # fmt: skip
    ref = expected_histograms(flux, spad, TDC, "all")
    grid = BinGrid(bin_s=TDC.bin_s, n_bins=300, t0_s=16 * TDC.bin_s)
    shifted = expected_histograms(flux, spad, TDC, "sst,multi_event", grid=grid)
    # sample phases restart at t0: a whole number of phase periods keeps them
    np.testing.assert_allclose(shifted["sst"], ref["sst"][16:316], rtol=2e-3, atol=1e-12)
    # the multi-event converter is free-running: away from the window start it is the same
    np.testing.assert_allclose(shifted["multi_event"][40:], ref["multi_event"][56:316], rtol=2e-3)


# One Monte-Carlo run per case, 20 batches: the corrected chi2/dof has null mean 1
# (the SST's on its differenced, nearly independent bins); 1.6 is several times its
# spread over the >= 60 bins used.
TABLE_II = dict(afterpulse_prob=0.002, crosstalk_h=0.03021, crosstalk_v=0.01087,
                crosstalk_d=0.00725, jitter_fwhm_s=150e-12)  # fmt: skip
CASES = {
    "np_10klux_jitter": (_spad("nonparalyzable", jitter_fwhm_s=150e-12), 1.8e6, 5.0),
    "passive_10klux_table_ii": (_spad("passive", **TABLE_II), 1.8e6, 5.0),
    "passive_dark_bright": (_spad("passive", afterpulse_prob=0.002), 0.0, 30.0),
    # a fixed output pulse after each rising edge (pulse_width_s <= dead time)
    "passive_pulse_10klux": (
        _spad("passive", pulse_width_s=4e-9, jitter_fwhm_s=150e-12),
        1.8e6,
        5.0,
    ),  # fmt: skip
    "paralyzable_pulse_dark": (_spad("paralyzable", pulse_width_s=4e-9), 0.0, 5.0),
}
NAMES = ["first_photon", "coincidence", "multi_event", "sst"]


@functools.cache
def _run(label: str) -> tuple[dict, dict, int]:
    spad, bg, mu = CASES[label]
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=mu, delay_s=20e-9,
                         background_cps=bg, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    n = 1500
    mc = monte_carlo_batches(flux, spad, TDC, NAMES, n_cycles=n, n_batches=20, seed=11)
    ex = expected_histograms(flux, spad, TDC, NAMES)
    return mc, ex, n


# first order where several SPADs fire within one dead time of the converter or
# window of the coincidence (docs/expected.md: measured error and regime)
APPROXIMATE = {("passive_dark_bright", "coincidence")}
# crosstalk pairs (a source and its prompt crosstalk) are modelled to first order for
# coincidence: measured chi2/dof 1.6 at 10 klux, 5 photons (20 x 3000 cycles), the
# steady rate 3 % high (docs/expected.md)
FIRST_ORDER_XT = {("passive_10klux_table_ii", "coincidence")}
PAIRS = [(label, name) for label in sorted(CASES) for name in NAMES]


@pytest.mark.parametrize(("label", "name"), PAIRS)
def test_expected_matches_monte_carlo(label: str, name: str) -> None:
    mc, ex, n = _run(label)
    c = compare(mc[name], ex[name], n, TDC.bin_s, window=(10e-9, 45e-9), difference=name == "sst")
    if (label, name) in APPROXIMATE:
        # 30 photons on 16 SPADs: measured ~1 % low and < 35 ps off in docs/expected.md
        assert abs(c.total_rel) < 0.03 and abs(c.centroid_diff_s) < 50e-12, c
    elif (label, name) in FIRST_ORDER_XT:
        # without the pairs: chi2/dof 6.3 and the total 4 % low
        assert c.chi2_dof < 2.5 and abs(c.total_rel) < 0.01, c
    else:
        assert c.chi2_dof < 1.6, c
        assert abs(c.centroid_sigma) < 4.0, c


def test_a_lone_spad_loses_no_edge_to_the_multi_event_converter() -> None:
    """All light on one SPAD, the others without carriers: its edges are at least its
    dead time (10 ns) apart, more than the converter's dead time plus the OR width
    (4 + 1 ns), so the converter converts every one; the histogram is that of an
    ideal converter (dead time 0) to rounding. The first-order converter (the OR
    stream as Poisson) loses ``int c`` of them (main at 176f3cb: 0.2 % of the counts
    at 30 photons)."""
    spad = _spad("nonparalyzable", dcr_cps=0.0)
    weights = np.zeros(16)
    weights[5] = 1.0
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=30.0, delay_s=20e-9,
                         weights=weights)  # fmt: skip
    ideal = dataclasses.replace(TDC, multi_event_dead_time_s=0.0)
    ex = expected_histograms(flux, spad, TDC, ["multi_event"])["multi_event"]
    ref = expected_histograms(flux, spad, ideal, ["multi_event"])["multi_event"]
    assert ref.sum() > 0.5
    np.testing.assert_allclose(ex, ref, rtol=1e-12, atol=1e-15)


def _multi_event_rate_by_definition(
    edge: np.ndarray, block: np.ndarray, moments: np.ndarray, ws: int, lag_weight: np.ndarray
) -> np.ndarray:
    """``_kernels.multi_event_rate`` written out from its docstring's definitions, one
    SPAD pair and one lag at a time, the freeness recursion by memoised calls (slow;
    no shared sums)."""
    span, span1, kap = moments
    n, ns = edge.shape
    bb = np.minimum(block, 1.0 - 1e-9)
    n_span = span.size
    n_w = 1 + max((m for m in range(1, lag_weight.size) if lag_weight[m] > 0.0), default=0)

    def rho(i: int, j: int, a: int, t: int) -> float:  # OR edge of i at t given j's at a
        if i == j:
            return 0.0
        q = [(1 - bb[k, a] - bb[k, t]) / ((1 - bb[k, a]) * (1 - bb[k, t])) for k in range(n)]
        others = np.prod([q[k] for k in range(n) if k not in (i, j)])
        return float(others / ((1 - bb[i, a]) * (1 - bb[j, t])))

    o = np.array([[edge[i, k] * np.prod([1 - bb[j, k] for j in range(n) if j != i])
                   for k in range(ns)] for i in range(n)])  # fmt: skip
    c = np.zeros((n, ns))
    s0 = span[0]
    for sweep in range(2):
        for k in range(ns):
            if k >= ws:
                c[:, k] = 0.0
                continue

            def conv_given(i: int, m: int, k: int = k) -> float:
                # conversions at lag m given i's OR edge at k, over Phi_i(m)
                u = (k - m) % ns
                wp = lag_weight[m] if m < lag_weight.size else 0.0
                return sum((wp * rho(i, j, u, k) + 1 - wp) * c[j, u] for j in range(n))

            memo: dict[tuple[int, int], float] = {}

            def phi(i: int, m: int, k: int = k, sweep: int = sweep, memo: dict = memo) -> float:
                if sweep == 0 or m >= n_w:
                    return 1.0
                if (i, m) not in memo:
                    num = 1 - sum(span[a] * conv_given(i, m + a) * phi(i, m + a)
                                  for a in range(1, n_span))  # fmt: skip
                    free = 1 - sum(span[a] * c[:, (k - m - a) % ns].sum() for a in range(n_span))
                    memo[(i, m)] = num / max(free + s0 * conv_given(i, m), 1e-12)
                return memo[(i, m)]

            def share(i: int, m: int, k: int = k, sweep: int = sweep) -> float:
                # the dead time's share of lag m, second order in the step (sweep 1)
                if sweep == 0:
                    return float(span[m])
                ok = o[i, k]
                a_i = (o[i, (k + 1) % ns] - o[i, (k - 1) % ns]) / (2 * ok) if ok > 0 else 0.0
                cm = c[:, (k - m) % ns].sum()
                if cm == 0.0:
                    return float(span[m] + a_i * span1[m])
                up = c[:, (k - m + 1) % ns].sum() if m > 1 else cm
                r_c = (up - c[:, (k - m - 1) % ns].sum()) / ((2 if m > 1 else 1) * cm)
                return float(span[m] + a_i * span1[m] + kap[m] * r_c)

            d = np.array([sum(share(i, m) * conv_given(i, m) * phi(i, m)
                              for m in range(1, n_span) if span[m] > 0)
                          for i in range(n)])  # fmt: skip
            r = o[:, k] / (1 - s0 * o[:, k])
            big_c = (r * np.maximum(1 - d, 0)).sum() / (1 + s0 * r.sum())
            c[:, k] = o[:, k] * np.maximum(1 - d - s0 * big_c, 0) / (1 - s0 * o[:, k])
    return c.sum(axis=0)


@pytest.mark.parametrize(
    ("seed", "ns", "ws", "reach"), [(0, 30, 26, 9.5), (1, 30, 26, 9.5), (2, 30, 30, 9.5),
                                    (3, 30, 26, 3.3)]
)  # fmt: skip
def test_multi_event_kernel_is_its_definition(seed: int, ns: int, ws: int, reach: float) -> None:
    """The kernel's shared sums (the pair factors split into per-SPAD parts, the
    freeness recursion over lags with the sums over SPADs taken once per lag) against
    the equations written out term by term, on random edges and step moments: 4 SPADs,
    30 steps, a dead time of 5 steps, lag weights falling to 0 beyond the dead time
    (and, the last case, inside it); and with the whole cycle converting (the first
    sweep's last steps seen by the second's first)."""
    rng = np.random.default_rng(seed)
    n = 4
    edge = rng.uniform(0.0, 0.25, (n, ns))
    block = rng.uniform(0.0, 0.3, (n, ns))
    span = np.array([0.2, 1.0, 1.0, 1.0, 0.7, 0.1])
    moments = np.stack([span, rng.uniform(-0.1, 0.1, 6), rng.uniform(-0.1, 0.1, 6)])
    lag_weight = np.clip(reach - np.arange(12), 0.0, 1.0)
    got = _kernels.multi_event_rate(edge, block, moments, ws, lag_weight)
    ref = _multi_event_rate_by_definition(edge, block, moments, ws, lag_weight)
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-14)
    assert np.all(got[ws:] == 0.0) and got[:ws].min() > 0.0


# Beyond the first-order converter: several SPAD edges per converter dead time
# (docs/expected.md, "Where the model is first order"). 20 x 3000 cycles, a seed of
# its own. Measured on 60 x 3000 cycles (s22's triplet closure): dark 50 photons
# chi2/dof 1.04-1.31, totals -0.27 .. -0.34 % (Monte-Carlo error 0.07-0.08 %); Table II
# dark 1.77 (the crosstalk first order); 100 klux totals -0.11 .. -0.26 % (error
# 0.04 %); s23's model: below, test_multi_event_totals_within_the_monte_carlo_error.
# The first-order converter gave 13.2-18.4, 28.8 and -0.77 .. -0.86 % on the same batches.
BRIGHT = {
    "paralyzable_dark_50": (_spad("paralyzable"), 0.0, 50.0, 1.6, 0.01),
    "passive_table_ii_dark_50": (_spad("passive", **TABLE_II), 0.0, 50.0, 2.5, 0.01),
    "nonparalyzable_100klux_50": (_spad("nonparalyzable"), 1.8e7, 50.0, 1.6, 0.005),
}


@pytest.mark.parametrize("label", sorted(BRIGHT))
def test_multi_event_beyond_first_order_in_the_converter_dead_time(label: str) -> None:
    spad, bg, mu, chi2_max, total_tol = BRIGHT[label]
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=mu, delay_s=20e-9,
                         background_cps=bg, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    n = 3000
    mc = monte_carlo_batches(flux, spad, TDC, ["multi_event"], n_cycles=n, n_batches=20, seed=17)
    ex = expected_histograms(flux, spad, TDC, ["multi_event"])["multi_event"]
    c = compare(mc["multi_event"], ex, n, TDC.bin_s, window=(10e-9, 45e-9))
    assert c.chi2_dof < chi2_max and abs(c.total_rel) < total_tol, c
    if bg == 0.0:  # at 100 klux the centroid of 10-45 ns is the background's (+4.4 s, 37 ps)
        assert abs(c.centroid_sigma) < 4.0, c


# s23: the totals within the Monte-Carlo's error where s22's model was 3.5-8 sigma low
# (docs/expected.md, "The closure's bias"): the freeness given the later edge from the
# converter's own recursion (100 klux: -0.24 -> -0.03 %, passive 5 photons -0.30 ->
# -0.01 %) and the OR blocking and dead-time shares second order in the step (dark 50
# photons -0.30 -> -0.05 %). 60 x 3000 cycles, a seed of their own: main at 00ff20c
# fails all three (-0.43, -0.28, -0.32 %: 6.4, 8.0, 9.0 sigma), this model -0.18, -0.07,
# -0.03 % (2.7, 2.0, 0.8 sigma).
TOTALS = {
    "nonparalyzable_dark_50": (_spad("nonparalyzable"), 0.0, 50.0),
    "nonparalyzable_100klux_50": (_spad("nonparalyzable"), 1.8e7, 50.0),
    "passive_100klux_5": (_spad("passive"), 1.8e7, 5.0),
}


@pytest.mark.parametrize("label", sorted(TOTALS))
def test_multi_event_totals_within_the_monte_carlo_error(label: str) -> None:
    spad, bg, mu = TOTALS[label]
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=mu, delay_s=20e-9,
                         background_cps=bg, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    n = 3000
    mc = monte_carlo_batches(flux, spad, TDC, ["multi_event"], n_cycles=n, n_batches=60, seed=23)
    tot = mc["multi_event"].sum(axis=1)
    err = tot.std(ddof=1) / np.sqrt(tot.size)
    ex = expected_histograms(flux, spad, TDC, ["multi_event"], n_cycles=n)["multi_event"]
    assert abs(ex.sum() - tot.mean()) < 4.0 * err, (ex.sum() / tot.mean() - 1, err / tot.mean())


def test_multi_event_is_second_order_in_the_chain_step() -> None:
    """A bright dark pulse (50 photons, each SPAD fires about once in it): the model at
    250 ps steps within 0.02 % of its value at 31.25 ps (uniform steps: 0.23 % low)."""
    spad = _spad("nonparalyzable")
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=50.0, delay_s=20e-9,
                         weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    coarse = expected_histograms(flux, spad, TDC, ["multi_event"])["multi_event"].sum()
    fine = expected_histograms(flux, spad, TDC, ["multi_event"], max_step_s=31.25e-12)
    assert abs(coarse / fine["multi_event"].sum() - 1.0) < 2e-4


def test_sst_saturation_needs_the_distribution_not_the_mean() -> None:
    spad = _spad("nonparalyzable")
    tdc = dataclasses.replace(TDC, sst_bits=2)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=40.0, delay_s=20e-9,
                         weights=np.linspace(0.2, 1.8, 16))  # fmt: skip
    sol = solve_macro_pixel(flux, spad)
    ex = expected_sst(sol, tdc, BinGrid.from_tdc(tdc))
    mean_level = np.minimum(
        np.interp((np.arange(320) + 0.5) * 250e-12, np.arange(sol.n_steps) * sol.dt_s,
                  sol.high.sum(0)), 3)  # fmt: skip
    assert np.max(mean_level - ex) > 0.3  # clipping the mean is wrong by far
    mc = monte_carlo_batches(flux, spad, tdc, ["sst"], n_cycles=1000, n_batches=20, seed=5)
    c = compare(mc["sst"], ex, 1000, TDC.bin_s, window=(10e-9, 45e-9), difference=True)
    assert c.chi2_dof < 1.6 and abs(c.centroid_sigma) < 4.0, c


def test_first_photon_null_p_values_are_uniform() -> None:
    """The multinomial noise model on Monte-Carlo histograms of the model's own case: the
    chi-square p-values of 16 independent runs must look uniform (KS), and their mean
    chi2/dof must be 1 within 4 of its standard errors (a covariance off by 20 % fails)."""
    from scipy import stats

    import detector
    import tdc as tdc_mod
    from expected.architectures import expected_first_photon
    from expected.noise import chi2_test, multinomial_covariance

    spad = _spad("passive", jitter_fwhm_s=150e-12)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=5.0, delay_s=20e-9,
                         background_cps=1.8e6, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    n = 1000
    p = expected_first_photon(solve_macro_pixel(flux, spad), TDC, BinGrid.from_tdc(TDC))
    cov = multinomial_covariance(p, n)
    res = []
    for child in np.random.SeedSequence(21).spawn(16):
        ev = detector.simulate(flux, spad, n_cycles=n, rng=np.random.default_rng(child), threads=1)
        h = tdc_mod.run_architectures(ev, TDC, ["first_photon"])["first_photon"].counts[0]
        res.append(chi2_test(h, n * p, cov))
    assert stats.kstest([r.p_value for r in res], "uniform").pvalue > 0.01
    mean = np.mean([r.chi2 / r.dof for r in res])
    assert abs(mean - 1.0) < 4.0 * np.sqrt(2.0 / (res[0].dof * len(res)))


SST_NULL = {
    "passive_10klux": (_spad("passive", jitter_fwhm_s=150e-12), 1.8e6, 5.0, 4),
    "passive_dark_saturating_2bit": (_spad("passive", jitter_fwhm_s=150e-12), 0.0, 20.0, 2),
}


@pytest.mark.parametrize("label", sorted(SST_NULL))
def test_sst_null_p_values_are_uniform(label: str) -> None:
    """The SST level covariance from the chain (``sst_level_covariance``, differenced):
    the p-values of 16 Monte-Carlo runs of the model's own case look uniform (KS) and
    their mean chi2/dof is 1 within 4 standard errors; the older pulse model, which
    leaves out the correlation of one SPAD's successive pulses (and saturation), is
    measured 6-11 % (2-bit saturating: ~90 %) high and must fail the same bound, so the
    test can tell the two apart."""
    from scipy import stats

    import detector
    import tdc as tdc_mod
    from expected.noise import chi2_test, sst_difference, sst_difference_covariance

    spad, bg, mu, bits = SST_NULL[label]
    tdc = dataclasses.replace(TDC, sst_bits=bits)
    grid = BinGrid.from_tdc(tdc)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=mu, delay_s=20e-9,
                         background_cps=bg, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    n = 1000
    sol = solve_macro_pixel(flux, spad)
    mean = sst_difference(n * expected_sst(sol, tdc, grid))
    cov = sst_difference_covariance(sol, tdc, grid, n)
    cov_old = sst_difference_covariance(sol, tdc, grid, n, method="pulses")
    res, old = [], []
    for child in np.random.SeedSequence(23).spawn(16):
        ev = detector.simulate(flux, spad, n_cycles=n, rng=np.random.default_rng(child), threads=1)
        d = sst_difference(tdc_mod.run_architectures(ev, tdc, ["sst"])["sst"].counts[0])
        res.append(chi2_test(d, mean, cov))
        old.append(chi2_test(d, mean, cov_old))
    assert stats.kstest([r.p_value for r in res], "uniform").pvalue > 0.01
    bound = 4.0 * np.sqrt(2.0 / (res[0].dof * len(res)))
    assert abs(np.mean([r.chi2 / r.dof for r in res]) - 1.0) < bound
    assert np.mean([r.chi2 / r.dof for r in old]) - 1.0 > bound


def test_sst_level_covariance_is_symmetric_psd_and_its_diagonal_the_variance() -> None:
    """Without saturation the diagonal is N sum_i p_i (1 - p_i) (exact Bernoulli variances
    of the chain's own read-out), within 5e-3 of the mean model's Poisson-binomial one
    (measured 3e-3 at the return's edges: read-out at the samples against the mean's
    cubic spline of the step instants)."""
    from expected.architectures import sst_moments
    from expected.noise import sst_level_covariance

    spad = _spad("nonparalyzable", jitter_fwhm_s=150e-12)
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=5.0, delay_s=20e-9,
                         background_cps=1.8e6, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    sol = solve_macro_pixel(flux, spad)
    grid = BinGrid.from_tdc(TDC)
    c = sst_level_covariance(sol, TDC, grid, 1000)
    np.testing.assert_allclose(c, c.T, rtol=0, atol=1e-12 * np.abs(c).max())
    assert np.linalg.eigvalsh(c).min() > 0.0
    var = 1000 * sst_moments(sol, TDC, grid)[1]
    np.testing.assert_allclose(np.diag(c), var, rtol=5e-3)


def test_signal_counts_fold_the_flux_into_the_period() -> None:
    from expected.rates import signal_counts

    spad = _spad("passive")
    # a return at 1 ns: its grid starts before 0 and wraps to the end of the cycle
    flux = gaussian_flux(LAYOUT, spad, period_s=PERIOD, signal_photons=8.0, delay_s=1e-9,
                         weights=np.arange(1.0, 17.0))  # fmt: skip
    counts = signal_counts(flux, 400)
    np.testing.assert_allclose(counts.sum(1), flux.signal_photons_per_cycle(), rtol=1e-12)
    t = (np.arange(400) + 0.5) * PERIOD / 400
    t = np.where(t > PERIOD / 2, t - PERIOD, t)  # the wrapped part is just before 0
    mean = (counts * t).sum(1) / counts.sum(1)
    np.testing.assert_allclose(mean, 1e-9, atol=2e-12)


def test_crosstalk_across_a_macro_pixel_border() -> None:
    """Two macro-pixels (8 x 4 SPADs), Table II effects: the neighbours outside the
    macro-pixel inject crosstalk into it (the OR architectures' external-only path)."""
    layout = SensorLayout(n_rows=8, n_cols=4, pitch_m=15e-6, macro_size=4)
    spad = _spad("passive", **TABLE_II)
    rng = np.random.default_rng(4)
    flux = gaussian_flux(layout, spad, period_s=PERIOD, signal_photons=10.0, delay_s=20e-9,
                         background_cps=1.8e6, weights=rng.uniform(0.5, 1.5, 32))  # fmt: skip
    names = ["first_photon", "multi_event", "sst"]
    n = 1500
    mc = monte_carlo_batches(flux, spad, TDC, names, n_cycles=n, n_batches=20, seed=8, macro=1)
    ex = expected_histograms(flux, spad, TDC, names, macro=1)
    for name in names:
        c = compare(mc[name], ex[name], n, TDC.bin_s, window=(10e-9, 45e-9),
                    difference=name == "sst")  # fmt: skip
        assert c.chi2_dof < 1.6 and abs(c.centroid_sigma) < 4.0, (name, c)


def test_whitening_turns_the_covariance_into_the_identity() -> None:
    from expected.noise import whitening

    rng = np.random.default_rng(4)
    a = rng.normal(size=(30, 30))
    cov = a @ a.T + 30 * np.eye(30)
    w = whitening(cov)
    np.testing.assert_allclose(w @ cov @ w.T, np.eye(30), atol=1e-9)
    r = rng.normal(size=30)
    assert np.isclose(float(r @ np.linalg.solve(cov, r)), float(np.sum((w @ r) ** 2)))


@pytest.mark.parametrize("model", ["nonparalyzable", "paralyzable", "passive"])
def test_trap_tables_built_on_cached_recharge_tables_equal_a_fresh_build(model) -> None:
    """chain_tables reuses the trap-free tables across afterpulse keys (spad_chain
    ``_recharge_tables``): after a build with other traps, every table equals the one
    built with empty caches, and the recharge part does change with the dead time."""
    from expected import spad_chain

    first = _spad(model, afterpulse_prob=0.05, afterpulse_tau_s=100e-9)
    other = _spad(model, afterpulse_prob=0.01, afterpulse_tau_s=30e-9, pulse_width_s=4e-9)
    chain_tables(first, 250e-12)
    reused = chain_tables(other, 250e-12)
    chain_tables.cache_clear()
    spad_chain._recharge_tables.cache_clear()
    fresh = chain_tables(other, 250e-12)
    for f in dataclasses.fields(fresh):
        a, b = getattr(reused, f.name), getattr(fresh, f.name)
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b, f.name
    assert np.array_equal(reused.trap_values[0], fresh.trap_values[0])
    longer = chain_tables(dataclasses.replace(other, dead_time_s=12e-9), 250e-12)
    assert longer.gl.size > fresh.gl.size
