"""The ghost's start search is sized in time (issue 13): a tcspc-like record of 8 ps bins.

Issue 12's ghost range is 0.5-10 ns after the return. The residual stack aligned on the
return used to span 80 *bins*: 0.64 ns at the ``tcspc`` preset's 8 ps, so a ghost 1.26 ns
out (the WISC ``irf`` files' second peak) got no start near it, and a 60 ps wide lobe is
invisible to a local fit started on the coarse delay grid (1.1 or 1.6 ns). Two synthetic
processed records of the ``tcspc`` preset's own model, ``g x Poisson(mu / g)``: one with a
ghost 1.26 ns after the return (named, its delay recovered within 4 of its errors) and one
without (nothing named). Fails on the bin-sized stack (the ghost is then missed). The
preset's 100 ns cycle and 50 ns dead time are shortened to 10 ns (the ``tlen-10000ps``
record's period) and 5 ns: the same first-photon physics at 1/75 of the cost.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from spadscan import calibrate as cal
from spadscan.config import load_config, resolve_config
from spadscan.measurement import Measurement, Run, instrument_config_toml

C_M_S = 299_792_458.0
N_BINS = 400  # 3.2 ns: the return 64 bins in, the ghost 157 bins after it
PRE = 64
DELAY_S = 1.26e-9
S_SIG = 0.1  # the single SPAD below pile-up, so the ghost's lobe shows (first photon)
GAIN = 0.02  # processed value per count: a peak of ~2000 counts
SETS = ["laser.rep_rate_hz=1e8", "spad.dead_time_s=5e-9"]


def _run(histogram: np.ndarray, name: str) -> Run:
    cfg = resolve_config(load_config("tcspc", None, SETS))
    d = float(cfg.target.distance_m)
    return Run(
        name=name,
        architecture="first_photon",
        n_cycles=int(cfg.scan.cycles_per_position),
        bin_s=float(cfg.tdc.bin_s),
        histogram=histogram,
        t0_s=2.0 * d / C_M_S - (PRE + 0.5) * float(cfg.tdc.bin_s),
        ambient_irradiance_w_m2=float(cfg.ambient.irradiance_w_m2),
        distance_m=d,
        reflectivity=float(cfg.target.reflectivity),
        counts_kind="processed",
    )


def _models(histogram: np.ndarray) -> list[cal.RunModel]:
    m = Measurement(
        config_toml=instrument_config_toml("tcspc", None, SETS), runs=(_run(histogram, "r"),)
    )
    return list(cal.build_models(m, seed=0, rays=2000))


@pytest.fixture(scope="module")
def records() -> dict[str, np.ndarray]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (model,) = _models(np.ones(N_BINS))
        nuis = {"s_sig": S_SIG, "s_bg": 1.0, "t_off": 0.0}
        mu = {
            "irf": model.expected(nuis, [("ghost", {"delay_s": DELAY_S, "ratio": 0.8})]),
            "unimodal": model.expected(nuis),
        }
    rng = np.random.default_rng(7)
    scale = 2000.0 / float(np.max(mu["unimodal"]))
    return {k: GAIN * rng.poisson(scale * v).astype(np.float64) for k, v in mu.items()}


def _calibrate(h: np.ndarray) -> cal.CalibrationResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cal.calibrate(_models(h), max_effects=1, candidates=("ghost",))


def test_the_stack_reaches_the_ghost_and_it_is_named(records) -> None:
    h = records["irf"]
    k = int(np.argmax(h))
    assert h[k + 157] > 0.1 * h[k]  # the lobe is there to be found
    r = _calibrate(h)
    assert r.named == ("ghost",)
    lag = r.structure["relative_to_return"]["ghost_peak_time_s"]
    assert lag == pytest.approx(DELAY_S, abs=3 * 8e-12)  # within 3 bins of the truth
    (ghost,) = r.candidates
    err = ghost.param_errors["delay_s"]
    assert err > 0 and abs(ghost.params["delay_s"] - DELAY_S) < 4 * err, ghost.params


def test_a_unimodal_record_names_nothing(records) -> None:
    r = _calibrate(records["unimodal"])
    assert r.named == ()
    (ghost,) = r.candidates
    assert ghost.delta_ic < r.threshold
