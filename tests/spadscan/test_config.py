"""Config: presets, order of --config and --set, validation naming the key."""

from __future__ import annotations

import pytest

from spadbase.errors import ConfigError, ParameterError
from spadscan.config import load_config, parse_set, resolve_config


@pytest.mark.parametrize("preset", ["lab", "automotive"])  # the paper's systems (Tables I, II)
def test_presets_resolve(preset: str) -> None:
    cfg = resolve_config(load_config(preset))
    assert cfg.spad.pdp == 0.05 and cfg.spad.fill_factor == 0.605  # Table II
    assert cfg.to_dict()["laser"]["wavelength_m"] == 840e-9  # Table I


def test_later_set_wins_and_config_file_applies_before_sets(tmp_path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[target]\nreflectivity = 0.2\ndistance_m = 4.0\n")
    cfg = resolve_config(
        load_config("lab", f, ["target.reflectivity=0.3", "target.reflectivity=0.4"])
    )
    assert cfg.target.reflectivity == 0.4 and cfg.target.distance_m == 4.0


def test_set_parses_toml_values_and_bare_words() -> None:
    assert parse_set("a.b=1e-9") == ("a", "b", 1e-9)
    assert parse_set("a.b=[1, 2]") == ("a", "b", [1, 2])
    assert parse_set("a.b=passive") == ("a", "b", "passive")


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("spad.pdp=1.2", r"spad\.pdp = 1\.2 is outside \[0, 1\]"),
        ("spad.nope=1", r"unknown key spad\.nope"),
        ("nope.key=1", r"unknown section \[nope\]"),
        ("spad.pdp=high", r"spad\.pdp = 'high'"),
        ("spad.dead_time_s=-1e-9", r"spad\.dead_time_s"),
        ("numerics.rays=2.5", r"numerics\.rays"),
        ("numerics.line_background=fast", r"numerics\.line_background = 'fast' is unknown"),
        ("numerics.background_levels=6", r"numerics\.background_levels"),
        ("galvo.enabled=1", r"galvo\.enabled"),
        ("target.reflectivity=1.5", r"target\.reflectivity"),
    ],
)
def test_bad_values_name_the_key(item: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        resolve_config(load_config("lab", None, [item]))


def test_range_errors_are_parameter_errors() -> None:
    with pytest.raises(ParameterError):
        resolve_config(load_config("lab", None, ["laser.avg_power_w=-1"]))


def test_unknown_preset_lists_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match="lab, automotive"):
        load_config("nope")
