"""Issue 12: the calibrated nuisances as config keys, and a config file naming its preset.

``instrument.background_scale`` and ``instrument.time_offset_s`` are read by
``optics.photon_flux`` (so by every command); their defaults leave the flux
bit-identical. A config file's ``preset = "..."`` line replaces a default preset;
an explicit ``--preset`` naming another one is a one-line error, exit 2.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import optics
from optics.instrument import InstrumentParams
from spadbase.errors import ConfigError
from spadscan.cli import main
from spadscan.config import load_config, resolve_config


@pytest.fixture(scope="module")
def traced():
    from spadscan.histogram import trace_plane_response

    config = resolve_config(load_config("lab", sets=["numerics.rays=4000"]))
    config = config.replace("ambient", irradiance_w_m2=1.6)
    return config, trace_plane_response(config, rng=np.random.default_rng(0))


def _flux(config, response, **inst):
    c = config
    return optics.photon_flux(
        response,
        c.laser,
        c.ambient,
        c.filter,
        dataclasses.replace(c.instrument, **inst),
        time_step_s=c.numerics.time_step_s,
    )


def test_defaults_leave_the_flux_bit_identical(traced) -> None:
    config, response = traced
    a = _flux(config, response)
    b = _flux(config, response, background_scale=1.0, time_offset_s=0.0)
    c = optics.photon_flux(
        response, config.laser, config.ambient, config.filter, InstrumentParams(),
        time_step_s=config.numerics.time_step_s,
    )  # fmt: skip
    for f in (b, c):
        assert np.array_equal(a.signal_rate_cps, f.signal_rate_cps)
        assert np.array_equal(a.t0_s, f.t0_s)
        assert np.array_equal(a.background_rate_cps, f.background_rate_cps)


def test_background_scale_multiplies_the_ambient_rate_only(traced) -> None:
    config, response = traced
    a, b = _flux(config, response), _flux(config, response, background_scale=2.5)
    assert np.all(a.background_rate_cps > 0)
    np.testing.assert_allclose(b.background_rate_cps, 2.5 * a.background_rate_cps, rtol=1e-15)
    assert np.array_equal(a.signal_rate_cps, b.signal_rate_cps)


def test_time_offset_is_a_delay_of_every_sample(traced) -> None:
    """The flux with ``time_offset_s = d`` is the flux of the response whose every
    return arrives ``d`` later (built independently: the samples' delays moved)."""
    config, response = traced
    d = 1.37e-9
    moved = dataclasses.replace(response, signal_delay_s=np.asarray(response.signal_delay_s) + d)
    a = _flux(config, response, time_offset_s=d).dense()
    b = _flux(config, moved).dense()
    assert a.t0_s == pytest.approx(b.t0_s, abs=1e-15)
    np.testing.assert_allclose(
        a.signal_rate_cps, b.signal_rate_cps, rtol=1e-12, atol=1e-12 * b.signal_rate_cps.max()
    )
    # and it moves the mean arrival by d, energy kept (no wrap: d + returns << period)
    c = _flux(config, response).dense()

    def mean_t(f):
        t = f.t0_s + (np.arange(f.signal_rate_cps.shape[-1]) + 0.5) * f.dt_s
        return float(np.sum(f.signal_rate_cps * t) / np.sum(f.signal_rate_cps))

    assert np.sum(a.signal_rate_cps) == pytest.approx(np.sum(c.signal_rate_cps), rel=1e-12)
    assert mean_t(a) - mean_t(c) == pytest.approx(d, abs=1e-13)


def test_keys_are_validated() -> None:
    with pytest.raises(ConfigError, match="instrument.background_scale"):
        resolve_config(load_config("lab", sets=["instrument.background_scale=-1"]))


def test_a_config_files_preset_line_is_the_base(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('preset = "automotive"\n[ambient]\nirradiance_w_m2 = 3.0\n')
    auto = resolve_config(load_config("automotive"))
    got = resolve_config(load_config("lab", [cfg], preset_is_default=True))
    assert got.receiver == auto.receiver and got.ambient.irradiance_w_m2 == 3.0
    # the same preset given explicitly is fine; another one, or two files disagreeing, not
    assert resolve_config(load_config("automotive", [cfg])).receiver == auto.receiver
    with pytest.raises(ConfigError, match="--preset lab"):
        load_config("lab", [cfg])
    other = tmp_path / "d.toml"
    other.write_text('preset = "lab"\n')
    with pytest.raises(ConfigError, match="d.toml"):
        load_config("lab", [cfg, other], preset_is_default=True)
    bad = tmp_path / "e.toml"
    bad.write_text('preset = "nope"\n')
    with pytest.raises(ConfigError, match="nope"):
        load_config("lab", [bad], preset_is_default=True)


def test_cli_takes_the_files_preset_and_refuses_another(tmp_path, capsys) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('preset = "automotive"\n')
    auto = resolve_config(load_config("automotive"))
    argv = ["spad", "--config", str(cfg), "--rows", "1", "--cols", "1", "--cycles", "200",
            "--json", "-"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["config"]["laser"]["rep_rate_hz"] == auto.laser.rep_rate_hz  # lab: 12 MHz
    assert main([*argv, "--preset", "lab"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--preset lab" in err[0] and "c.toml" in err[0], err


def test_every_candidate_at_its_limits_is_a_valid_config() -> None:
    """What the fit may return, calibrated.toml must be able to hold: each catalogue
    effect's parameters at both ends of its fit limits map onto config keys the
    simulator accepts (the ghost's ratio reached 1.07 on the WISC irf; the key
    used to stop at 1). The phase skew's limits are per offset (the 16th is minus
    the others' sum), so it is taken with all offsets but one at zero."""
    from spadscan.calibrate import CANDIDATES, _apply, effect_overrides
    from spadscan.config import load_config, resolve_config

    cfg = resolve_config(load_config("lab"))
    for name, cand in CANDIDATES.items():
        if name == "dead_time_model":
            continue
        for end in (0, 1):
            if name == "tdc_phase_skew":
                values = dict.fromkeys(cand.params, 0.0)
                values[cand.params[0]] = cand.limits[cand.params[0]][end] * 0.999
            else:
                values = {k: lim[end] for k, lim in cand.limits.items()}
            _apply(cfg, effect_overrides(name, values, cfg))
