"""The presets of the measured instruments (issue 13): they resolve and say what the data say."""

from __future__ import annotations

import math
import re
from importlib import resources

import pytest

from spadbase.constants import C_M_S
from spadbase.errors import ConfigError
from spadscan.config import PRESETS, load_config, resolve_config

INSTRUMENTS = ("tmf8820", "tmf8829", "tcspc")


@pytest.mark.parametrize("preset", INSTRUMENTS)
def test_instrument_preset_resolves(preset: str) -> None:
    assert preset in PRESETS
    cfg = resolve_config(load_config(preset))
    assert cfg.tdc.n_bins >= 54  # the TMF8829 fills 54 whole bins of its 64 (docs/real_data.md)
    assert cfg.tdc.window_s < cfg.laser.period_s  # the histogram fits in one cycle


TAGS = re.compile(r"\[(datasheet|driver|inferred|assumed|log|upstream)[^\]]*\]")
# the emitter, receiver, SPAD and bin values the issue asks to be sourced
SOURCED = (
    "wavelength_m",
    "avg_power_w",
    "rep_rate_hz",
    "pulse_fwhm_s",
    "lens_focal_length_m",
    "lens_diameter_m",
    "sensor_rows",
    "pdp",
    "pitch_m",
    "dead_time_s",
    "bin_s",
    "window_s",
)


@pytest.mark.parametrize("preset", INSTRUMENTS)
def test_every_value_names_its_source(preset: str) -> None:
    """The emitter, receiver, SPAD and bin values each carry a source tag on their line."""
    text = resources.files("spadscan.presets").joinpath(f"{preset}.toml").read_text()
    lines = {m.group(1): m.group(0) for m in re.finditer(r"^([a-z_]+) = .*$", text, re.M)}
    keys = SOURCED + (("illumination_fov_x_rad",) if preset != "tcspc" else ())
    untagged = [lines[k] for k in keys if not TAGS.search(lines[k])]
    assert untagged == []


def test_flash_presets_hold_the_inferred_bins() -> None:
    """TMF8820: 94.4 ps = 14.15 mm per bin, 128 bins; TMF8829: 816 ps = 122.3 mm, 54 bins."""
    a = resolve_config(load_config("tmf8820"))
    assert a.laser.is_flash and not a.galvo.enabled and a.receiver.type == "lens"
    assert C_M_S * a.tdc.bin_s / 2 == pytest.approx(14.15e-3, rel=1e-3)
    assert a.tdc.n_bins == 128
    zones = (a.receiver.sensor_rows // a.receiver.macro_size) ** 2
    assert zones == 9
    # 3 zones of macro_size x pitch across 33 deg through the focal length
    side = a.receiver.sensor_cols * a.spad.pitch_m
    fov = 2 * math.degrees(math.atan(0.5 * side / a.receiver.lens_focal_length_m))
    assert fov == pytest.approx(33.0, abs=0.01)
    b = resolve_config(load_config("tmf8829"))
    assert C_M_S * b.tdc.bin_s / 2 == pytest.approx(0.12231, rel=1e-3) and b.tdc.n_bins == 54
    assert (b.receiver.sensor_rows // b.receiver.macro_size) == 16


@pytest.mark.parametrize(
    ("sets", "words"),
    [
        (["laser.illumination_fov_y_rad=0.0"], "a flash needs both full angles"),
        (["laser.fan_angle_rad=0.26"], "a line laser or a flash, not both"),
        (["laser.illumination_fov_x_rad=3.5"], "laser.illumination_fov_x_rad = 3.5"),
    ],
)
def test_flash_keys_are_checked(sets: list[str], words: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(words)):
        resolve_config(load_config("tmf8820", None, sets))


def test_paper_presets_have_no_flash() -> None:
    for preset in ("lab", "automotive"):
        laser = resolve_config(load_config(preset)).laser
        assert not laser.is_flash and laser.illumination_fov_x_rad == 0.0
