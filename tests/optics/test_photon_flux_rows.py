"""PhotonFlux in row form: rows per (SPAD, cluster of delays) against the dense equation.

The reference below evaluates the module's equation on one dense grid per SPAD,
written from the docstring (linear deposit on the nodes of ``dt``, then
an FFT convolution with :func:`optics.pulse_kernel`), independently of the row
construction. Rows must give the same rates wherever they are put together
(:meth:`PhotonFlux.dense`), and stay small for a column whose macro-pixels see
10 m and 190 m at once.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import fftconvolve

from optics.ambient import AmbientParams
from optics.filter import FilterParams
from optics.flux import PhotonFlux
from optics.instrument import InstrumentParams
from optics.laser import LaserParams
from optics.photon_flux import photon_flux, pulse_kernel
from raycast.response import OpticalResponse, Truth
from raycast.sensor import SensorLayout

C_M_S = 299_792_458.0
DT = 50e-12
FILTER = FilterParams(center_m=840e-9, bandwidth_m=20e-9, transmission=0.9)
DARK = AmbientParams(irradiance_w_m2=0.0)
COLUMN = SensorLayout(n_rows=120, n_cols=4, pitch_m=15e-6)  # the automotive column: 30 macro-pixels


def _laser(rep_rate_hz: float = 750e3, shape: str = "gaussian") -> LaserParams:
    kw: dict[str, object] = dict(
        wavelength_m=840e-9, avg_power_w=30e-3, rep_rate_hz=rep_rate_hz, pulse_fwhm_s=4e-9,
        pulse_shape=shape, divergence_rad=0.5e-3, beam_waist_m=0.75e-3,
    )  # fmt: skip
    if shape == "gaussian_exp_tail":
        kw.update(tail_fraction=0.1, tail_tau_s=1.5e-9)
    return LaserParams(**kw)  # type: ignore[arg-type]


def _response(layout, spad, delay_s, fraction) -> OpticalResponse:
    n_macro = layout.n_macro
    truth = Truth(range_m=np.full(n_macro, np.nan), reflectivity=np.full(n_macro, np.nan),
                  incidence_rad=np.full(n_macro, np.nan), material=("",) * n_macro,
                  object_id=np.full(n_macro, -1))  # fmt: skip
    return OpticalResponse(
        layout=layout, signal_spad=np.asarray(spad, dtype=np.int64),
        signal_delay_s=np.asarray(delay_s, dtype=np.float64),
        signal_fraction=np.asarray(fraction, dtype=np.float64),
        signal_std_error=np.zeros(n_macro), background_coupling_m2=np.zeros(layout.n_spad),
        truth=truth,
    )  # fmt: skip


def column_samples(seed=0, n_per_spad=10, spread_s=0.3e-9, two_objects=(7,)):
    """A scan column: each macro-pixel sees one range in 10..200 m (shuffled), ten samples
    per SPAD spread over 0.3 ns; the macro-pixels in ``two_objects`` also see 190 m."""
    rng = np.random.default_rng(seed)
    ranges = np.linspace(10.0, 200.0, COLUMN.n_macro)
    rng.shuffle(ranges)
    spad, delay, frac = [], [], []
    for s in range(COLUMN.n_spad):
        m = COLUMN.macro_of_spad[s]
        spad += [s] * n_per_spad
        delay += list(2 * ranges[m] / C_M_S + rng.uniform(-spread_s / 2, spread_s / 2, n_per_spad))
        frac += list(rng.uniform(0.5, 1.5, n_per_spad) * 1e-13 * (50 / ranges[m]) ** 2)
        if m in two_objects:
            spad += [s] * 3
            delay += list(2 * 190.0 / C_M_S + rng.uniform(-spread_s / 2, spread_s / 2, 3))
            frac += [2e-15] * 3
    return np.array(spad), np.array(delay), np.array(frac)


def dense_reference(layout, spad, delay, frac, laser, dt=DT, extra=()):
    """The equation on one grid per SPAD: R_{s,i} = N/dt sum_k w_k [(1-a) K(i-m) + a K(i-m-1)]."""
    spad = np.concatenate([spad, *[e[0] for e in extra]]).astype(np.int64)
    delay = np.concatenate([delay, *[e[1] for e in extra]])
    frac = np.concatenate([frac, *[e[2] for e in extra]])
    delay = np.mod(delay, laser.period_s)
    j_lo, kernel = pulse_kernel(laser, dt)
    x = delay / dt
    node = np.floor(x).astype(np.int64)
    a = x - node
    lo, hi = node.min(), node.max() + 1
    binned = np.zeros((layout.n_spad, hi - lo + 1))
    np.add.at(binned, (spad, node - lo), frac * (1 - a))
    np.add.at(binned, (spad, node - lo + 1), frac * a)
    rate = fftconvolve(binned, kernel[np.newaxis, :], axes=1) * (laser.photons_per_pulse / dt)
    return (lo + j_lo) * dt, rate


def _assert_equal_rates(flux, t0, ref):
    """flux.dense() == the reference grid (rows are zero-padded to one length: the dense
    grid may run on past the reference, with zeros)."""
    dense = flux.dense()
    assert dense.t0_s == pytest.approx(t0, abs=1e-6 * DT)
    assert dense.n_t >= ref.shape[1]
    got = dense.signal_rate_cps
    np.testing.assert_allclose(got[:, : ref.shape[1]], ref, rtol=0, atol=1e-12 * ref.max())
    assert not got[:, ref.shape[1] :].any()


@pytest.mark.parametrize("shape", ["gaussian", "gaussian_exp_tail"])
def test_rows_equal_the_dense_equation(shape):
    laser = _laser(shape=shape)
    spad, delay, frac = column_samples()
    flux = photon_flux(_response(COLUMN, spad, delay, frac), laser, DARK, FILTER)
    assert not flux.is_dense and np.all(np.diff(flux.row_spad) >= 0)
    t0, ref = dense_reference(COLUMN, spad, delay, frac, laser)
    _assert_equal_rates(flux, t0, ref)
    dense = flux.dense()
    # energy: N sum_k w_k per SPAD, exactly up to float error
    expected = np.bincount(spad, weights=frac, minlength=COLUMN.n_spad) * laser.photons_per_pulse
    np.testing.assert_allclose(flux.signal_photons_per_cycle(), expected, rtol=1e-12)
    np.testing.assert_allclose(dense.signal_photons_per_cycle(), expected, rtol=1e-12)
    # row starts lie on the grid of dt (grids of all positions line up)
    steps = flux.t0_s / DT
    np.testing.assert_allclose(steps, np.rint(steps), rtol=0, atol=1e-6)


def test_two_objects_in_one_macro_pixel_stay_small():
    """10 m and 190 m in one macro-pixel (and 10..200 m along the column): two rows per SPAD
    there, each a pulse span long, where one grid would span the whole 1.27 us."""
    laser = _laser()
    spad, delay, frac = column_samples(two_objects=(7,))
    resp = _response(COLUMN, spad, delay, frac)
    flux = photon_flux(resp, laser, DARK, FILTER)
    _, kernel = pulse_kernel(laser, DT)
    spads_7 = np.flatnonzero(COLUMN.macro_of_spad == 7)
    assert np.all(np.bincount(flux.row_spad, minlength=COLUMN.n_spad)[spads_7] == 2)
    assert flux.n_rows <= COLUMN.n_spad + 16
    assert flux.n_t <= kernel.size + 20  # pulse span + the 0.3 ns spread of a cluster
    assert flux.signal_rate_cps.nbytes < 3e6  # against ~100 MB for one dense grid
    assert flux.dense().signal_rate_cps.shape[1] > 20 * flux.n_t


def test_a_long_cluster_is_cut_into_rows_that_add_up():
    """One SPAD whose samples spread continuously over 300 ns (a grazing surface): rows of at
    most about two kernel lengths, overlapping, and their sum is the equation."""
    laser = _laser()
    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6)
    delay = np.linspace(500e-9, 800e-9, 400)
    spad = np.full(delay.size, 5)
    frac = np.full(delay.size, 1e-12)
    flux = photon_flux(_response(layout, spad, delay, frac), laser, DARK, FILTER)
    _, kernel = pulse_kernel(laser, DT)
    assert flux.n_rows > 4 and flux.n_t <= 2 * kernel.size + 2
    t0, ref = dense_reference(layout, spad, delay, frac, laser)
    _assert_equal_rates(flux, t0, ref)


def test_rows_with_stray_light_ghost_and_wrap():
    """Stray light on every SPAD, a ghost, and a return beyond the period (it wraps): the
    rows still equal the equation on one grid."""
    laser = _laser(rep_rate_hz=12e6)
    layout = SensorLayout(n_rows=8, n_cols=4, pitch_m=15e-6)
    inst = InstrumentParams(stray_delays_s=(0.8e-9,), stray_power_ratios=(2e-6,),
                            ghost_delay_s=1.3e-9, ghost_fraction=0.05)  # fmt: skip
    spad = np.array([0, 3, 17, 17, 30])
    delay = np.array([20e-9, 21e-9, 40e-9, laser.period_s + 5e-9, 70e-9])
    frac = np.array([1e-9, 2e-9, 5e-10, 3e-10, 1e-9])
    flux = photon_flux(_response(layout, spad, delay, frac), laser, DARK, FILTER, inst)
    # the reference: the same samples plus the instrument's, as the docstring lists them
    s_sp = np.arange(layout.n_spad)
    s_d = np.full(layout.n_spad, 0.8e-9)
    s_w = np.full(layout.n_spad, 2e-6 / 16)
    all_sp = np.concatenate([spad, s_sp])
    all_d = np.concatenate([delay, s_d])
    all_w = np.concatenate([frac, s_w])
    extra = [(all_sp, all_d + 1.3e-9, all_w * 0.05), (s_sp, s_d, s_w)]
    t0, ref = dense_reference(layout, spad, delay, frac, laser, extra=extra)
    _assert_equal_rates(flux, t0, ref)


def test_no_samples_gives_no_rows():
    flux = photon_flux(_response(COLUMN, [], [], []), _laser(), DARK, FILTER)
    assert flux.n_rows == 0 and flux.signal_rate_cps.shape[0] == 0
    assert flux.signal_photons_per_cycle().shape == (COLUMN.n_spad,)
    assert flux.dense().signal_rate_cps.shape == (COLUMN.n_spad, 0)


def test_dense_form_helpers_and_off_grid_rows():
    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6)
    sig = np.arange(32.0).reshape(16, 2)
    dense = PhotonFlux(layout, 1e-9, 1e-10, sig, np.zeros(16), 1e-6)
    assert dense.is_dense and dense.dense() is dense
    np.testing.assert_array_equal(dense.row_spad_index(), np.arange(16))
    np.testing.assert_array_equal(dense.row_t0_s(), np.full(16, 1e-9))
    assert dense.time_edges_s().shape == (3,)
    rows = PhotonFlux(layout, np.array([0.0, 3e-10, 1e-9]), 1e-10, np.ones((3, 4)),
                      np.zeros(16), 1e-6, row_spad=np.array([2, 2, 9]))  # fmt: skip
    assert rows.time_edges_s().shape == (3, 5)
    d = rows.dense()
    assert d.t0_s == 0.0 and d.n_t == 14
    assert d.signal_rate_cps[2, 3] == 2.0 and d.signal_rate_cps[2, 0] == 1.0  # rows overlap: add
    np.testing.assert_allclose(rows.signal_photons_per_cycle(), d.signal_photons_per_cycle())
    off = PhotonFlux(layout, np.array([0.0, 0.5e-10]), 1e-10, np.ones((2, 4)), np.zeros(16),
                     1e-6, row_spad=np.array([0, 1]))  # fmt: skip
    with pytest.raises(ValueError, match="common grid"):
        off.dense()
