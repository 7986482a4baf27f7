"""Raw instrument data -> measurement files (``spadscan.measurement``, ``docs/real_data.md``).

One function per instrument turns what :mod:`spadscan.importers.tmf8820`,
:mod:`~spadscan.importers.tmf8829` and :mod:`~spadscan.importers.tcspc_irf` read into a
:class:`~spadscan.measurement.Measurement` whose runs follow the format's conventions (time
zero at the emitted pulse's centre, the instrument's macro-pixel order, SI units). What the
raw files do not hold is taken from the instrument's resolved config (bin width, cycles,
ambient) and said so in the run's ``*_source`` attributes; what the sensor itself reported
(its distances, confidences, temperature) is kept as extra run attributes, which the reader
keeps and ignores. ``spadscan import`` (``spadscan/commands/import_data.py``) is the command.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spadbase.constants import C_M_S
from spadscan.importers._common import RawDataError
from spadscan.measurement import Measurement, Run

if TYPE_CHECKING:
    from spadscan.config import Config
    from spadscan.importers.tcspc_irf import TcspcIrf
    from spadscan.importers.tmf8820 import Tmf8820Captures
    from spadscan.importers.tmf8829 import Tmf8829Log

__all__ = [
    "TMF8820_ZONE_OF_MACRO",
    "subbin_peak",
    "tmf8820_measurement",
    "ZONE_ROW_OF_TMF8829_HISTOGRAMS",
    "nearest_macro_pixel",
    "tmf8829_filled_bins",
    "tmf8829_measurement",
    "tcspc_irf_measurement",
    "irf_pre_bins",
]

# Sensor zone (row-major as the TMF8820 reports it) seen by each macro-pixel of the tmf8820
# preset (row-major over the 3 x 3 zones of its sensor layout): np.rot90 of the 3 x 3 grid.
# Chosen blind on the even captures by benchmarks/bench_tmf8820_reproduction.py (both scenes
# pick it), and it is upstream's sensor_frame.jpeg read as zone positions on the die, which
# the lens inverts (docs/real_data.md).
TMF8820_ZONE_OF_MACRO: tuple[int, ...] = tuple(
    int(z) for z in np.rot90(np.arange(9).reshape(3, 3)).reshape(-1)
)

_CYCLES_SOURCE = (
    "the instrument config's scan.cycles_per_position (not in the file; its preset says "
    "whether it is assumed or inferred)"
)


def subbin_peak(h: np.ndarray, background: float) -> float:
    """The highest bin's position refined by a parabola through the log of its 3 bins.

    Parameters
    ----------
    h : (n,) array
        Counts.
    background : float
        Subtracted before the logarithm (counts per bin).

    Returns
    -------
    float
        Peak position in bins, bin k's centre at k (exact for a Gaussian peak).

    Examples
    --------
    >>> t = np.arange(20.0)
    >>> round(subbin_peak(1000 * np.exp(-0.5 * ((t - 7.3) / 1.2) ** 2) + 5, 5.0), 6)
    7.3
    """
    k = int(np.argmax(h))
    if k <= 0 or k >= h.size - 1:
        return float(k)
    y = np.log(np.maximum(np.asarray(h[k - 1 : k + 2], dtype=np.float64) - background, 1e-300))
    den = y[0] - 2 * y[1] + y[2]
    return float(k + (0.5 * (y[0] - y[2]) / den if den < 0 else 0.0))


def _t0_from_peak(peak_bin: float, bin_s: float) -> float:
    # bin k covers [t0 + k b, t0 + (k + 1) b): its centre, index k of subbin_peak, sits at
    # t0 + (k + 1/2) b, which is time zero for the reference peak
    return -(peak_bin + 0.5) * bin_s


def tmf8820_measurement(
    captures: Tmf8820Captures,
    config: Config,
    config_toml: str,
    scene: str,
    *,
    description: str,
    attrs: dict[str, Any] | None = None,
) -> Measurement:
    """The TMF8820 captures as scene runs, one per capture.

    Parameters
    ----------
    captures : Tmf8820Captures
        As read by :func:`spadscan.importers.tmf8820.read_tmf8820`.
    config : Config
        The instrument resolved (``tdc.bin_s``, ``scan.cycles_per_position``,
        ``ambient.irradiance_w_m2`` are taken from it).
    config_toml : str
        ``/instrument`` ``config_toml`` (the preset line and the overrides).
    scene : str
        The scene path relative to the measurement file (a scene TOML naming the STL).
    description : str
    attrs : dict, optional
        Root attributes (provenance).

    Returns
    -------
    Measurement
        Runs ``capture_000``...: ``histogram`` int64 [9, 128] in the preset's macro-pixel
        order (:data:`TMF8820_ZONE_OF_MACRO`), ``reference_histogram`` [128], ``pose`` as
        stored (sensor -> world), ``t0_s`` from the capture's reference peak.
    """
    bin_s = float(config.tdc.bin_s)
    order = np.asarray(TMF8820_ZONE_OF_MACRO)
    runs = []
    for i, cap in enumerate(captures.captures):
        ref = cap.reference_histogram.astype(np.float64)
        # the reference has almost no background: the median of its first 8 bins (1-9 counts)
        peak = subbin_peak(ref, float(np.median(ref[:8])))
        depths = np.where(np.isnan(cap.depths_m), 0.0, cap.depths_m)[:, order]
        runs.append(
            Run(
                name=f"capture_{i:03d}",
                architecture="multi_event",
                n_cycles=int(config.scan.cycles_per_position),
                bin_s=bin_s,
                histogram=cap.histograms[order],
                t0_s=_t0_from_peak(peak, bin_s),
                ambient_irradiance_w_m2=float(config.ambient.irradiance_w_m2),
                scene=scene,
                pose=cap.pose_matrix,
                reference_histogram=cap.reference_histogram,
                attrs={
                    "capture_index": i,
                    "reference_peak_bin": peak,
                    "sensor_zone_of_macro_pixel": order.astype(np.int64),
                    # 0 = no object, as the sensor reports it; macro-pixel order
                    "sensor_depths_m": depths,
                    "sensor_confidences": cap.confidences[:, order],
                    "sensor_temperature_c": cap.temperature_c,
                    "joint_angles_rad": np.asarray(cap.joint_angles_rad),
                    "cycles_source": _CYCLES_SOURCE,
                    "t0_source": "[inferred] -(reference peak + 1/2) x bin_s: the sensor's "
                    "distances start at the reference peak (docs/real_data.md)",
                    "pose_source": "as stored in the captures (sensor frame -> world); the "
                    "sensor's range zero lies 2.6-2.8 cm ahead of its origin along +z "
                    "(docs/real_data.md), not applied here",
                },
            )
        )
    return Measurement(
        config_toml=config_toml,
        runs=tuple(runs),
        description=description,
        attrs=dict(attrs or {}),
    )


ZONE_ROW_OF_TMF8829_HISTOGRAMS = 0
"""[inferred] The log's ``mp_histo[i][*]`` is the histogram of zone (row 0, column i).

The log repeats one histogram over the 16 entries of each of its rows; read as zone (row 0,
column i) for log row i, the histograms' returns match the reported distances of zone row 0
in all 416 (frame, histogram) pairs to 0.024 bins rms (the next best reading, 0.42 bins;
``benchmarks/real_data_stats.py``, key ``histogram_i_is_zone_row_R_column_i``). Why the
logger files them so is not documented: the log holds zone row 0's 16 histograms a frame."""


def tmf8829_filled_bins(configuration: Mapping[str, Any]) -> int:
    """[inferred] The logged bins that hold whole TDC bins: ``histogram_bins >> bin_shift``.

    The log's configuration says ``histogram_bins = 218`` raw TDC bins summed ``2^bin_shift``
    = 4 to a logged bin: 54 whole bins (0-53), bin 54 holding 2 raw bins, bins 55-63 none.
    The data agree: bins 55-63 are zero in every zone and reference histogram of the log, and
    bin 54 holds 0.5004 of the mean of bins 45-53 (pooled over the 416 zone histograms;
    median 0.499), as half a bin of flat background must (docs/real_data.md). The importer keeps
    the whole bins; a model of a 54.5-bin window has no half bin.

    >>> tmf8829_filled_bins({"histogram_bins": 218, "bin_shift": 2})
    54

    Raises
    ------
    ValueError
        One line naming the key, when either is missing or the bins do not fit the 64 logged.
    """
    try:
        n = int(configuration["histogram_bins"]) >> int(configuration["bin_shift"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            "configuration: histogram_bins and bin_shift must be integers (the filled bins)"
        ) from None
    if not 0 < n <= N_TMF8829_LOGGED_BINS:
        raise ValueError(
            f"configuration: histogram_bins >> bin_shift = {n} is not 1-{N_TMF8829_LOGGED_BINS}"
        )
    return n


N_TMF8829_LOGGED_BINS = 64
"""Bins per logged TMF8829 histogram."""


def nearest_macro_pixel(config: Config, tan_x: float, tan_y: float) -> tuple[int, float, float]:
    r"""The preset's macro-pixel looking nearest a direction, up to the grid's mirror symmetry.

    A lens over a grid of macro-pixels of pitch :math:`p = m\,a / f` (``macro_size`` SPADs of
    pitch :math:`a` behind focal length :math:`f`) puts macro-pixel (row :math:`i`, column
    :math:`j`) of an :math:`n_r \times n_c` grid at the tangents
    :math:`((j - (n_c - 1)/2)\,p,\ (i - (n_r - 1)/2)\,p)` from the axis (pinhole model; exact
    for the macro-pixels' centre rays of ``receiver.type = "lens"``, tested). The row and
    column nearest ``|tan_y|`` and ``|tan_x|`` are taken: a plane perpendicular to the axis
    under a flash symmetric about it looks the same from the 4 mirror images, so the signs
    (which way the sensor's rows run) do not matter.

    Returns
    -------
    (int, float, float)
        The row-major macro-pixel index and its tangents (x, y).

    >>> from spadscan.config import load_config, resolve_config
    >>> cfg = resolve_config(load_config("tmf8829", None, []))
    >>> k, tx, ty = nearest_macro_pixel(cfg, -7.5 / 12, -7.5 / 16)  # zone (0, 0) of the log
    >>> k, round(tx, 4), round(ty, 4)  # row 13 (tan 5.5 / 12), column 15
    (223, 0.625, 0.4583)
    """
    rec = config.receiver
    n_r, n_c = rec.sensor_rows // rec.macro_size, rec.sensor_cols // rec.macro_size
    pitch = rec.macro_size * config.spad.pitch_m / rec.lens_focal_length_m
    t_r = (np.arange(n_r) - (n_r - 1) / 2) * pitch
    t_c = (np.arange(n_c) - (n_c - 1) / 2) * pitch
    # of two equally near (mirror) rows or columns the later one: the positive tangent
    i = int(n_r - 1 - np.argmin(np.abs(t_r - abs(tan_y))[::-1]))
    j = int(n_c - 1 - np.argmin(np.abs(t_c - abs(tan_x))[::-1]))
    return i * n_c + j, float(t_c[j]), float(t_r[i])


def tmf8829_measurement(
    log: Tmf8829Log,
    config: Config,
    config_toml: str,
    *,
    description: str,
    attrs: dict[str, Any] | None = None,
) -> Measurement:
    """The TMF8829 log as one run per frame and zone of zone row 0.

    The log repeats one histogram across the 16 entries of each row: it holds 16 distinct
    histograms a frame, those of zone row 0 (:data:`ZONE_ROW_OF_TMF8829_HISTOGRAMS`,
    inferred). Each becomes a one-dimensional run ``frame_FFF_zone_r00_cCC`` of a plane
    perpendicular to the axis seen by the preset's macro-pixel nearest the zone's direction
    (:func:`nearest_macro_pixel`, run attribute ``macro_pixel``), at the depth that puts that
    macro-pixel's centre ray at the zone's reported distance: ``d / sqrt(1 + tx^2 + ty^2)``
    with the macro-pixel's tangents. The log's scene (an oblique wall, an object at 0.25 m
    over rows 1-15) is not documented; a plane per zone is the geometry the log gives.

    Parameters
    ----------
    log : Tmf8829Log
    config : Config
        The instrument resolved (``tdc.bin_s``, ``scan.cycles_per_position``,
        ``ambient.irradiance_w_m2``, ``target.reflectivity``, the receiver's grid).
    config_toml : str
    description : str
    attrs : dict, optional

    Returns
    -------
    Measurement
        Runs of a ``histogram`` [54] (the logged bins that hold whole TDC bins,
        :func:`tmf8829_filled_bins`; the logged 64 kept in ``logged_histogram``) and the sum
        of the frame's 8 reference histograms, on the same bins, as ``reference_histogram``
        (the 8 of 64 bins kept in ``reference_histograms``).
    """
    bin_s = float(config.tdc.bin_s)
    zr = ZONE_ROW_OF_TMF8829_HISTOGRAMS
    try:
        n_bins = tmf8829_filled_bins(log.configuration)
    except ValueError as e:
        raise RawDataError(Path(log.path), str(e)) from None
    runs = []
    for f in log.frames:
        ref = f.reference_histograms.sum(axis=0)
        peak = subbin_peak(ref.astype(np.float64), float(np.median(ref[40:n_bins])))
        t0 = _t0_from_peak(peak, bin_s)
        for c in range(f.zone_histograms.shape[0]):
            d = float(f.distances_m[zr, c, 0])
            x, y, z = (float(v) for v in f.xyz_m[zr, c, 0])
            reported = np.isfinite(d) and np.isfinite(z) and z > 0
            # the zone's direction from its reported position (a pinhole projection, [log]);
            # none reported: the pinhole pitches of the log (1/12, 1/16 per zone)
            tx, ty = (x / z, y / z) if reported else ((c - 7.5) / 12.0, (zr - 7.5) / 16.0)
            k, px, py = nearest_macro_pixel(config, tx, ty)
            depth = d / float(np.sqrt(1.0 + px**2 + py**2)) if reported else None
            runs.append(
                Run(
                    name=f"frame_{f.frame_number:03d}_zone_r{zr:02d}_c{c:02d}",
                    architecture="multi_event",
                    n_cycles=int(config.scan.cycles_per_position),
                    bin_s=bin_s,
                    histogram=f.zone_histograms[c, 0, :n_bins],
                    t0_s=t0,
                    ambient_irradiance_w_m2=float(config.ambient.irradiance_w_m2),
                    distance_m=depth if depth is not None else float(config.target.distance_m),
                    reflectivity=float(config.target.reflectivity),
                    reference_histogram=ref[:n_bins],
                    attrs={
                        "frame_number": f.frame_number,
                        "zone_row": zr,
                        "zone_column": c,
                        "log_row_index": c,
                        "zone_source": "[inferred] the log's mp_histo[i][*] is zone (row 0, "
                        "column i): its returns match zone row 0's reported distances "
                        "(docs/real_data.md)",
                        "macro_pixel": k,
                        "macro_pixel_source": (
                            "the preset's macro-pixel nearest the zone's direction "
                            f"(tan {tx:.4f}, {ty:.4f}; the macro-pixel's {px:.4f}, {py:.4f}), "
                            "up to the mirror symmetry of a perpendicular plane"
                        ),
                        "sensor_distance_m": d if reported else 0.0,
                        "sensor_xyz_m": np.array([x, y, z]) if reported else np.zeros(3),
                        "sensor_signal": float(np.nan_to_num(f.signal[zr, c, 0])),
                        "sensor_xtalk": float(f.xtalk[zr, c]),
                        "sensor_noise": float(f.noise[zr, c]),
                        "sensor_temperature_c": f.temperature_c,
                        "reference_histograms": f.reference_histograms,
                        "logged_histogram": f.zone_histograms[c, 0],
                        "histogram_source": (
                            f"[inferred] bins 0-{n_bins - 1} of the logged 64 "
                            "(logged_histogram), those that hold whole TDC bins: "
                            "histogram_bins >> bin_shift [log]; bin "
                            f"{n_bins} holds part of one, the rest none (docs/real_data.md)"
                        ),
                        "reference_peak_bin": peak,
                        "distance_source": (
                            "a plane perpendicular to the axis at the depth that puts the "
                            "macro-pixel's centre ray at the zone's reported distance "
                            "(sensor_distance_m); the log's scene is undocumented"
                            if reported
                            else "[assumed] the preset's target.distance_m: the zone "
                            "reported no distance"
                        ),
                        "reflectivity_source": "[assumed] the preset's target.reflectivity",
                        "cycles_source": _CYCLES_SOURCE,
                        "t0_source": "[inferred] -(reference peak + 1/2) x bin_s",
                    },
                )
            )
    return Measurement(
        config_toml=config_toml,
        runs=tuple(runs),
        description=description,
        attrs=dict(attrs or {}),
    )


def irf_pre_bins(values: np.ndarray) -> int:
    """Bins at the record's end that belong before its peak (the wrapped rising edge).

    The WISC IRFs are circularly shifted to put the peak at index 0, so the rising edge sits
    at the end of the record. The edge is the run of bins above 1 % of the peak that ends
    the record; 16 bins of baseline are kept before it, at least 64 bins (0.5 ns at 8 ps) in
    all, at most a quarter of the record.

    Examples
    --------
    >>> v = np.zeros(400); v[0] = 1.0; v[-3:] = [0.2, 0.5, 0.9]
    >>> irf_pre_bins(v)
    64
    """
    peak = float(values.max())
    k = 0
    while k < values.size // 2 and values[-k - 1] > 0.01 * peak:
        k += 1
    return int(min(max(64, k + 16), values.size // 4))


def tcspc_irf_measurement(
    irfs: Sequence[TcspcIrf],
    names: Sequence[str],
    config: Config,
    config_toml: str,
    *,
    description: str,
    attrs: dict[str, Any] | None = None,
) -> Measurement:
    """WISC IRFs as processed runs, one per file.

    Parameters
    ----------
    irfs : sequence of TcspcIrf
    names : sequence of str
        The run names (one per IRF, distinct).
    config : Config
        The instrument resolved (``scan.cycles_per_position``, ``ambient.irradiance_w_m2``,
        ``target.distance_m``, ``target.reflectivity``).
    config_toml : str
    description : str
    attrs : dict, optional

    Returns
    -------
    Measurement
        Runs with ``counts_kind = "processed"``, a float ``histogram`` [n] rolled by
        :func:`irf_pre_bins` so the rising edge precedes the peak, ``t0_s`` putting the
        peak bin's centre at the believed target's return, ``2 target.distance_m / c``
        (the files' only time origin is their peak; a model of the run expects its
        return there).
    """
    runs = []
    for irf, name in zip(irfs, names, strict=True):
        pre = irf_pre_bins(irf.values)
        # the files' time origin is their peak: put it at the believed target's return
        return_s = 2.0 * float(config.target.distance_m) / C_M_S
        runs.append(
            Run(
                name=name,
                architecture="first_photon",
                n_cycles=int(config.scan.cycles_per_position),
                bin_s=irf.bin_s,
                histogram=np.roll(irf.values, pre),
                t0_s=return_s - (pre + 0.5) * irf.bin_s,
                ambient_irradiance_w_m2=float(config.ambient.irradiance_w_m2),
                distance_m=float(config.target.distance_m),
                reflectivity=float(config.target.reflectivity),
                counts_kind="processed",
                attrs={
                    "source_file": Path(irf.path).name,
                    "irf_scene": irf.scene,
                    "irf_mode": irf.mode,
                    "irf_kind": irf.kind,
                    "irf_date": irf.date,
                    "roll_bins": pre,
                    "period_s": irf.length_s,
                    "cycles_source": _CYCLES_SOURCE + " (processed values: no count meaning)",
                    "target_source": "[assumed] the preset's target.distance_m and "
                    "target.reflectivity: the files say nothing of the surface",
                    "t0_source": "the peak bin's centre at the target's return 2 d / c "
                    "(upstream rotated the peak to index 0, so the files' only time origin "
                    "is their peak; the last roll_bins bins, its rising edge, moved before it)",
                },
            )
        )
    return Measurement(
        config_toml=config_toml,
        runs=tuple(runs),
        description=description,
        attrs=dict(attrs or {}),
    )
