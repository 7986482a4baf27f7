"""The numba kernels against slow references.

- The whole Monte-Carlo under ``NUMBA_DISABLE_JIT=1`` (the same code run by the
  Python interpreter, in a subprocess) gives bit-identical events.
- The alias table reproduces its weights exactly; the signal folding matches a
  plain numpy fold.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from detector import _kernels

SCRIPT = textwrap.dedent(
    """
    import dataclasses, sys
    import numpy as np
    from detector import SpadParams, simulate
    from optics.flux import PhotonFlux
    from raycast.sensor import SensorLayout

    lay = SensorLayout(n_rows=3, n_cols=3, pitch_m=15e-6, macro_size=1)
    t = np.arange(200) * 0.5e-9 - 20e-9
    sig = np.exp(-0.5 * ((t - 30e-9) / 3e-9) ** 2)[None, :] * np.linspace(1, 3, 9)[:, None] * 2e8
    flux = PhotonFlux(layout=lay, t0_s=-20e-9, dt_s=0.5e-9, signal_rate_cps=sig,
                      background_rate_cps=np.full(9, 2e7), period_s=100e-9)
    base = SpadParams(pdp=0.5, fill_factor=0.8, pitch_m=15e-6, dead_time_s=10e-9,
        dead_time_model="passive", pulse_width_s=0.0, dcr_cps=tuple(np.linspace(1e5, 5e5, 9)),
        afterpulse_prob=0.2, afterpulse_tau_s=(5e-9, 40e-9), afterpulse_weights=(0.6, 0.4),
        crosstalk_h=0.1, crosstalk_v=0.05, crosstalk_d=0.03, jitter_fwhm_s=200e-12,
        jitter_tail_fraction=0.2, jitter_tail_tau_s=300e-12, crosstalk_delay_s=0.2e-9)
    out = {}
    for m in ("nonparalyzable", "paralyzable", "passive"):
        ev = simulate(flux, dataclasses.replace(base, dead_time_model=m), n_cycles=40,
                      rng=np.random.default_rng(np.random.SeedSequence(7)))
        out[m] = ev.data
    np.savez(sys.argv[1], **out)
    """
)


def _run(path: Path, disable_jit: bool) -> dict[str, np.ndarray]:
    env = dict(os.environ)
    env["NUMBA_DISABLE_JIT"] = "1" if disable_jit else "0"
    subprocess.run([sys.executable, "-c", SCRIPT, str(path)], check=True, env=env, timeout=300)
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def test_advance_kernel_equals_interpreted_reference(tmp_path):
    jit = _run(tmp_path / "jit.npz", disable_jit=False)
    ref = _run(tmp_path / "ref.npz", disable_jit=True)
    for model, data in jit.items():
        assert data.shape[0] > 300, model
        assert np.array_equal(data, ref[model]), model


def test_build_alias_reproduces_weights():
    w = np.array([0.0, 1.0, 5.0, 0.25, 3.0, 0.0, 7.5, 1e-9])
    q, alias = _kernels.build_alias(w)
    k = w.size
    implied = q / k
    np.add.at(implied, alias, (1.0 - q) / k)
    assert np.allclose(implied, w / w.sum(), rtol=1e-12, atol=1e-15)


def _fold_reference(signal, t0, dt, period, fine):
    """Rate on a fine grid of [0, period), by summing the windings of each grid bin."""
    t = (np.arange(int(round(period / fine))) + 0.5) * fine
    out = np.zeros((signal.shape[0], t.size))
    n_t = signal.shape[1]
    for w in range(int(np.floor(t0 / period)) - 1, int(np.ceil((t0 + n_t * dt) / period)) + 1):
        j = np.floor((t + w * period - t0) / dt).astype(int)
        ok = (j >= 0) & (j < n_t)
        out[:, ok] += signal[:, j[ok]]
    return out


def test_fold_signal_matches_numpy_windings():
    rng = np.random.default_rng(3)
    period = 100e-9
    for t0, dt, n_t in ((-20e-9, 1e-9, 60), (30e-9, 2e-9, 90), (5e-9, 1e-9, 250)):
        sig = rng.random((3, n_t)) * (rng.random((3, n_t)) > 0.3)
        ptr, start, rate, cum, lam = _kernels.fold_signal(
            sig, np.arange(3), np.full(3, t0), dt, period, 0.7, 3
        )
        fine = 0.25e-9
        ref = 0.7 * _fold_reference(sig, t0, dt, period, fine)
        tmid = (np.arange(ref.shape[1]) + 0.5) * fine
        for i in range(3):
            lo, hi = ptr[i], ptr[i + 1]
            ends = np.append(start[lo + 1 : hi], np.inf)
            got = np.zeros_like(tmid)
            for s, e, r in zip(start[lo:hi], ends, rate[lo:hi], strict=True):
                got[(tmid >= s) & (tmid < e)] = r
            # zero-rate gaps are not stored: a piece runs to its own end only
            ref_i = ref[i]
            inside = ref_i > 0
            assert np.allclose(got[inside], ref_i[inside], rtol=1e-12)
            assert np.isclose(lam[i], ref_i.sum() * fine, rtol=1e-12)
            assert np.all(np.diff(start[lo:hi]) > 0) and np.all(cum[lo:hi][1:] >= cum[lo:hi][:-1])


def test_stable_order_is_numpys_stable_argsort():
    """fold_signal's hand-written merge sort gives numpy's stable permutation, ties
    (many equal keys, signed zeros) in input order, for lengths around powers of two,
    and for inputs made of sorted runs (its sweep's events: one run per signal row)
    with ties across the runs, 1 to 9 runs (odd counts leave a run unmerged in a pass)."""
    rng = np.random.default_rng(7)
    for n in (0, 1, 2, 3, 7, 8, 9, 31, 64, 65, 1000):
        keys = rng.integers(0, max(1, n // 3), n).astype(np.float64) * 1e-9
        keys[rng.random(n) < 0.1] = -0.0
        cut = np.sort(rng.integers(0, n + 1, rng.integers(0, 9)))
        runs = np.concatenate([np.sort(part) for part in np.split(keys, cut)])
        for k in (keys, rng.random(n), np.sort(keys), np.sort(keys)[::-1].copy(), runs):
            got = _kernels.stable_order(k)
            np.testing.assert_array_equal(got, np.argsort(k, kind="stable"))
            np.testing.assert_array_equal(got, _kernels.stable_order.py_func(k))
