"""Configuration: presets, ``--config`` files and ``--set`` overrides, validated.

The only module that reads TOML. The order is preset, then ``--config FILE``,
then each ``--set section.key=value`` in turn (a later one wins). A config file
may name its preset in a top-level line ``preset = "NAME"``: it replaces the
command's default preset; an explicit ``--preset`` naming another one is an
error (exit 2), as are two files naming different ones. Every section
maps to one frozen parameter dataclass whose field names are the TOML keys; the
dataclass checks its own ranges in ``__post_init__``. Here we add what a
dataclass cannot know: unknown sections and keys, missing keys and wrong types
(through pydantic, strict mode), so that a mistake fails before any work with
a message naming the key.

Degrees appear only at this surface: ``scan.*_deg`` and ``target.tilt_deg`` are
converted to radians once, by the properties of :class:`ScanParams` and
:class:`TargetParams`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import math
import tomllib
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import pydantic

from spadbase.errors import ConfigError, check_range

__all__ = [
    "Config",
    "NumericsParams",
    "ScanParams",
    "TargetParams",
    "PRESETS",
    "SCAN_PATTERNS",
    "LINE_BACKGROUNDS",
    "SECTIONS",
    "load_config",
    "parse_set",
    "effective_preset",
    "preset_names",
    "resolve_config",
]


SCAN_PATTERNS: tuple[str, ...] = ("line", "raster")
LINE_BACKGROUNDS: tuple[str, ...] = ("adaptive", "ratio", "coverage")


@dataclass(frozen=True, kw_only=True)
class ScanParams:
    """The scan pattern of Table I (degrees at the config surface).

    pattern : str
        ``line``: a line laser lights one column of macro-pixels at a time and
        the head (laser and receiver together) turns from column to column;
        ``raster``: the galvos point the beam and the receiver at one position
        at a time (the lab scanner).
    frame_rate_hz : float
        Frames per second the scan must sustain; positions x cycles x frame
        rate may not exceed ``laser.rep_rate_hz``. 0 = no frame-rate budget.
    """

    fov_x_deg: float
    fov_y_deg: float
    res_x_deg: float
    res_y_deg: float
    cycles_per_position: int
    pattern: str = "line"
    frame_rate_hz: float = 0.0

    def __post_init__(self) -> None:
        for key in ("fov_x_deg", "fov_y_deg", "res_x_deg", "res_y_deg"):
            check_range(f"scan.{key}", getattr(self, key), 0.0, 180.0, low_open=True)
        check_range("scan.cycles_per_position", self.cycles_per_position, 1)
        if self.pattern not in SCAN_PATTERNS:
            raise ConfigError(
                f"scan.pattern = {self.pattern!r} is unknown; valid: {', '.join(SCAN_PATTERNS)}"
            )
        check_range("scan.frame_rate_hz", self.frame_rate_hz, 0.0)
        for fov, res in (("fov_x_deg", "res_x_deg"), ("fov_y_deg", "res_y_deg")):
            n = getattr(self, fov) / getattr(self, res)
            if abs(n - round(n)) > 1e-9 * n:
                raise ConfigError(
                    f"scan.{fov} = {getattr(self, fov):g} is not a whole number of "
                    f"scan.{res} = {getattr(self, res):g} steps"
                )

    @property
    def n_cols(self) -> int:
        """Columns of the frame, fov_x / res_x [-]."""
        return round(self.fov_x_deg / self.res_x_deg)

    @property
    def n_rows(self) -> int:
        """Rows of the frame, fov_y / res_y [-]."""
        return round(self.fov_y_deg / self.res_y_deg)

    @cached_property
    def fov_x_rad(self) -> float:
        return math.radians(self.fov_x_deg)

    @cached_property
    def fov_y_rad(self) -> float:
        return math.radians(self.fov_y_deg)

    @cached_property
    def res_x_rad(self) -> float:
        return math.radians(self.res_x_deg)

    @cached_property
    def res_y_rad(self) -> float:
        return math.radians(self.res_y_deg)


@dataclass(frozen=True, kw_only=True)
class TargetParams:
    """A single test target: a plane at ``distance_m`` (degrees at the config surface).

    ``offset_m`` shifts the target's centre sideways (perpendicular to the
    boresight), ``size_m`` is the side of the square plane.
    """

    distance_m: float
    reflectivity: float
    tilt_deg: float
    offset_m: float = 0.0
    size_m: float = 20.0
    gloss_exponent: float = 200.0

    def __post_init__(self) -> None:
        check_range("target.distance_m", self.distance_m, 0.0, low_open=True)
        check_range("target.reflectivity", self.reflectivity, 0.0, 1.0)
        check_range("target.tilt_deg", self.tilt_deg, -89.0, 89.0)
        check_range("target.offset_m", self.offset_m)
        check_range("target.size_m", self.size_m, 0.0, low_open=True)
        check_range("target.gloss_exponent", self.gloss_exponent, 0.0)

    @cached_property
    def tilt_rad(self) -> float:
        return math.radians(self.tilt_deg)


@dataclass(frozen=True, kw_only=True)
class NumericsParams:
    """Accuracy settings, not physics [defaults in brackets].

    rays : int
        Receiver rays per scan position, sampled over the entrance pupil and
        the array's field [200000].
    max_specular_bounces : int
        Cap on specular chains in the scene [4].
    time_step_s : float
        Fine time grid of the photon flux [50 ps].
    threads : int
        Threads that share a ray batch; 0 = one per core [0].
    line_background : str
        Each SPAD's background coupling in a line scan's column: ``adaptive``, the
        quadrature of the SPADs' image refined at edges (every SPAD within ~2 % rms on
        the street, ~+0.5 CPU-s a default frame), or ``ratio``, the column's ~5 rays
        per SPAD scaled by a traced geometry (faster, 11-20 % rms at textures and
        edges; ``benchmarks/bench_background.py``, docs/scan.md), or ``coverage``, the
        exact areas of the faces each SPAD sees (fewer SPADs beyond 5 % on the street,
        849 against 1203 of 91 038, but a heavier tail and ~+3 ms a column; levels 4
        is better for less: docs/scan.md) [adaptive].
    background_levels : int
        The adaptive quadrature's depth: its finest cells are ``pitch / 2**levels``.
        3 costs a default frame about what the coarser quadrature of before did (SPADs
        beyond 5 % of a 1024-ray reference on the street: 1203 of 91 038); 4 is ~3x more
        accurate (584) for ~+0.3 CPU-s a frame (docs/scan.md, "Background per SPAD") [3].
    """

    rays: int = 200_000
    max_specular_bounces: int = 4
    time_step_s: float = 50e-12
    threads: int = 0
    line_background: str = "adaptive"
    background_levels: int = 3

    def __post_init__(self) -> None:
        check_range("numerics.rays", self.rays, 1)
        check_range("numerics.max_specular_bounces", self.max_specular_bounces, 1, 16)
        check_range("numerics.time_step_s", self.time_step_s, 0.0, 1e-9, low_open=True)
        check_range("numerics.threads", self.threads, 0, 256)
        # 4**levels rays per SPAD are cached per instrument: ~12 MB at 4, ~50 MB at 5
        check_range("numerics.background_levels", self.background_levels, 1, 5)
        if self.line_background not in LINE_BACKGROUNDS:
            raise ConfigError(
                f"numerics.line_background = {self.line_background!r} is unknown; "
                f"valid: {', '.join(LINE_BACKGROUNDS)}"
            )


# Section name -> "module:Class". Imported lazily so that reading a config never
# loads embreex or numba.
SECTIONS: dict[str, str] = {
    "laser": "optics.laser:LaserParams",
    "ambient": "optics.ambient:AmbientParams",
    "filter": "optics.filter:FilterParams",
    "instrument": "optics.instrument:InstrumentParams",
    "receiver": "raycast.receiver:ReceiverParams",
    "galvo": "raycast.galvo:GalvoParams",
    "spad": "detector.params:SpadParams",
    "tdc": "tdc.params:TdcParams",
    "scan": "spadscan.config:ScanParams",
    "target": "spadscan.config:TargetParams",
    "numerics": "spadscan.config:NumericsParams",
}

PRESETS: tuple[str, ...] = ("lab", "automotive", "tmf8820", "tmf8829", "tcspc")


def preset_names() -> tuple[str, ...]:
    """Names of the presets shipped in ``spadscan/presets``."""
    return PRESETS


def _section_class(name: str) -> type:
    module, cls = SECTIONS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def _read_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML ({exc})") from None


def _load_preset(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise ConfigError(f"--preset {name!r} is unknown; valid presets: {', '.join(PRESETS)}")
    text = resources.files("spadscan.presets").joinpath(f"{name}.toml").read_text()
    return _read_toml(text, f"preset {name}")


def _merge(base: dict[str, Any], update: Mapping[str, Any], source: str) -> None:
    for section, values in update.items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"{source}: top-level key {section!r} must be a [section] table")
        base.setdefault(section, {}).update(values)


def parse_set(item: str) -> tuple[str, str, Any]:
    """Parse one ``--set section.key=value``; the value is a TOML value or a bare word."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    dotted, text = item.split("=", 1)
    parts = dotted.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return parts[0], parts[1], value


def _read_config_file(path: Path) -> dict[str, Any]:
    """One ``--config`` file as a dict; every failure is one :class:`ConfigError` naming it."""
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise ConfigError(f"--config {path}: is a directory, not a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"--config {path}: cannot read ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"--config {path}: not UTF-8 text (byte {exc.start}); TOML files are UTF-8"
        ) from None
    return _read_toml(text, str(path))


def _paths(config_path: str | Path | Sequence[str | Path] | None) -> list[Path]:
    if config_path is None:
        return []
    if isinstance(config_path, str | Path):
        return [Path(config_path)]
    return [Path(p) for p in config_path]


def _file_preset(
    preset: str | None, layers: Sequence[tuple[Path, dict[str, Any]]], preset_is_default: bool
) -> str | None:
    """The preset after the config files' ``preset = "..."`` lines (removed from the layers).

    A file's line replaces a default preset (or none); an explicit ``--preset`` must
    name the same preset; two files must agree.
    """
    named: list[tuple[Path, str]] = []
    for path, layer in layers:
        if "preset" not in layer:
            continue
        value = layer.pop("preset")
        if not isinstance(value, str):
            raise ConfigError(f"{path}: preset = {value!r} must be a preset name (a string)")
        if value not in PRESETS:
            raise ConfigError(
                f"{path}: preset {value!r} is unknown; valid presets: {', '.join(PRESETS)}"
            )
        named.append((path, value))
    if not named:
        return preset
    first_path, first = named[0]
    for path, value in named[1:]:
        if value != first:
            raise ConfigError(
                f"{path}: preset = {value!r}, but {first_path} names preset = {first!r}"
            )
    if preset is not None and not preset_is_default and preset != first:
        raise ConfigError(
            f"--preset {preset}: {first_path} names preset = {first!r}; give one, or the same"
        )
    return first


def load_config(
    preset: str | None = "lab",
    config_path: str | Path | Sequence[str | Path] | None = None,
    sets: Sequence[str] = (),
    *,
    preset_is_default: bool = False,
) -> dict[str, Any]:
    """Merge preset, config files and ``--set`` overrides into a raw dict (unvalidated).

    Parameters
    ----------
    preset : str or None
        Preset name (``lab``, ``automotive``) or None for none.
    config_path : path, sequence of paths or None
        ``--config`` files, layered in order: each key of a later file replaces
        the same key of an earlier one (as ``--set`` does), other keys stay. A file
        may name its preset in a top-level line ``preset = "lab"`` (as
        ``calibrated.toml`` does): then that preset is the base.
    sets : sequence of str
        ``section.key=value`` overrides, applied last, in order.
    preset_is_default : bool
        ``preset`` was not asked for (the command's default): a config file's
        ``preset`` line replaces it. Otherwise a file naming another preset is an
        error.

    Raises
    ------
    ConfigError
        Naming the file or ``--set`` item: unreadable, not UTF-8, not TOML, or a
        number that is not finite (``inf``, ``nan``, ``1e400``); a ``preset`` line
        that is unknown, differs from another file's, or from an explicit ``--preset``.
    """
    layers = []
    for path in _paths(config_path):
        layer = _read_config_file(path)
        _check_finite(layer, f"--config {path}")
        layers.append((path, layer))
    preset = _file_preset(preset, layers, preset_is_default)
    raw: dict[str, Any] = _load_preset(preset) if preset else {}
    for path, layer in layers:
        _merge(raw, layer, str(path))
    for item in sets:
        section, key, value = parse_set(item)
        _check_finite({section: {key: value}}, "--set")
        raw.setdefault(section, {})[key] = value
    return raw


def effective_preset(
    preset: str | None,
    config_path: str | Path | Sequence[str | Path] | None,
    *,
    preset_is_default: bool = False,
) -> str | None:
    """The preset :func:`load_config` would use with these arguments (same errors)."""
    layers = [(p, _read_config_file(p)) for p in _paths(config_path)]
    return _file_preset(preset, layers, preset_is_default)


def _check_finite(layer: Mapping[str, Any], source: str) -> None:
    """Refuse non-finite numbers before any work (TOML reads ``1e400`` as ``inf``).

    No key of the model takes an infinity or a NaN; let through, they failed
    mid-run naming an internal quantity instead of the key.
    """

    def bad(v: Any) -> bool:
        if isinstance(v, float):
            return not math.isfinite(v)
        if isinstance(v, list | tuple):
            return any(bad(x) for x in v)
        return False

    for section, values in layer.items():
        if not isinstance(values, Mapping):
            continue
        for key, value in values.items():
            if bad(value):
                raise ConfigError(
                    f"{section}.{key} = {value!r} is not a finite number ({source}; "
                    "a literal beyond 1.8e308 reads as inf)"
                )


def _tuples(value: Any) -> Any:
    """TOML arrays arrive as lists; parameter dataclasses hold tuples."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


@functools.cache
def _schema(name: str) -> type[pydantic.BaseModel]:
    """A strict pydantic model of a section's dataclass fields (types and unknown keys)."""
    cls = _section_class(name)
    hints = typing.get_type_hints(cls)
    spec: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else ...
        spec[f.name] = (hints[f.name], default)
    config = pydantic.ConfigDict(strict=True, extra="forbid")
    return pydantic.create_model(f"{name}_schema", __config__=config, **spec)


def _build_section(name: str, values: Mapping[str, Any]) -> Any:
    data = {k: _tuples(v) for k, v in values.items()}
    try:
        checked = _schema(name).model_validate(data)
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        key = f"{name}.{'.'.join(str(p) for p in err['loc'][:1])}"
        if err["type"] == "extra_forbidden":
            valid = ", ".join(_schema(name).model_fields)
            raise ConfigError(f"unknown key {key} (valid keys of [{name}]: {valid})") from None
        if err["type"] == "missing":
            raise ConfigError(f"missing key {key}") from None
        got = values.get(str(err["loc"][0]), err.get("input"))
        raise ConfigError(f"{key} = {got!r}: {err['msg'].lower()}") from None
    return _section_class(name)(**{k: getattr(checked, k) for k in type(checked).model_fields})


@dataclass(frozen=True, eq=False)
class Config:
    """A validated configuration: the raw dict and one parameter object per section."""

    raw: dict[str, Any]
    params: dict[str, Any] = field(repr=False)

    def __getattr__(self, name: str) -> Any:
        params = self.__dict__.get("params", {})
        if name in params:
            return params[name]
        raise AttributeError(name)

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as plain data (echoed in every JSON output)."""
        return copy.deepcopy(self.raw)

    def replace(self, section: str, **changes: Any) -> Config:
        """A copy with keys of one section changed (re-validated by the section's class)."""
        if section not in self.params:
            raise ConfigError(f"unknown section [{section}]")
        new = dataclasses.replace(self.params[section], **changes)
        raw = copy.deepcopy(self.raw)
        raw[section] = dataclasses.asdict(new)
        return Config(raw=raw, params={**self.params, section: new})


def resolve_config(raw: Mapping[str, Any]) -> Config:
    """Validate a raw config dict; raise :class:`ConfigError` naming the first bad key."""
    for section in raw:
        if section not in SECTIONS:
            valid = ", ".join(SECTIONS)
            raise ConfigError(f"unknown section [{section}] (valid sections: {valid})")
    _check_finite(raw, "config")
    params = {name: _build_section(name, raw.get(name, {})) for name in SECTIONS}
    _check_across_sections(params)
    resolved = {name: dataclasses.asdict(p) for name, p in params.items()}
    return Config(raw=resolved, params=params)


def _check_across_sections(params: Mapping[str, Any]) -> None:
    """What no single section can refuse on its own, before any work.

    ``spad.dead_time_s = 0`` with ``spad.pulse_width_s = 0`` ("the output pulse
    lasts the dead time") gives output pulses of zero width: the SST, which
    samples the SPAD outputs' levels, then sees nothing and reports an empty
    histogram as a valid result (issue 16, item 8). A SPAD with no dead time is
    also outside the passive-recharge model (its time constant is the dead
    time), so it is refused rather than modelled.
    """
    spad = params.get("spad")
    if spad is None:
        return
    if spad.dead_time_s <= 0.0:
        from spadbase.errors import ParameterError

        raise ParameterError(
            "spad.dead_time_s",
            spad.dead_time_s,
            reason="must be > 0: a SPAD without dead time has output pulses of zero width "
            "(spad.pulse_width_s = 0 means 'the dead time'), which the SST cannot sample; "
            "use a short dead time such as 1e-10",
        )
