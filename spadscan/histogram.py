r"""One macro-pixel looking at a Lambertian plane: config -> histograms of every TDC -> depth.

The composition behind ``spadscan histogram`` (issue 4; Patanwala et al.,
sections II and IV): the preset's instrument and a Lambertian plane at
``target.distance_m`` are traced (``raycast``), the optical response becomes
incident photon rates (``optics``), the SPAD Monte-Carlo turns them into
avalanches (``detector``) and *the same avalanches* are handed to every
architecture (``tdc``), whose histograms give a depth each (CMM by default).

Stages and their seeds
----------------------
``SeedSequence(seed).spawn(len(STAGES))`` gives one child per random stage,
in the order of :data:`STAGES`: the ray tracing first, the SPAD Monte-Carlo
second. Reusing a traced response (``response=``) therefore leaves the
avalanches of a seed unchanged.

The SPADs simulated
-------------------
Only the reported macro-pixel is reported, so only it and a halo of
:data:`HALO_MACRO_PIXELS` macro-pixels on every side are handed to the SPAD
Monte-Carlo (``spads="macro_pixel"``, the default; :func:`simulation_window`):
on the automotive column 3 of 30 macro-pixels, 48 of 480 SPADs. The halo
carries the crosstalk that SPADs outside the macro-pixel send into it, and
the dead time their own neighbours impose on them. A carrier from beyond the
halo has to cross at least ``macro_size + 1`` = 5 SPAD borders, each with a
crosstalk probability of at most :math:`p_v + 2 p_d` into the next row (0.025
on the paper's Table II): the crosstalk lost is :math:`O(p^5)`, below
:math:`10^{-6}` of the macro-pixel's avalanches (computed with
``detector.expected_crosstalk_counts`` and checked against the Monte-Carlo of
the whole array in ``tests/spadscan/test_histogram.py``). The avalanches are
drawn from another stream than the whole array's, so a run differs from
``spads="array"`` bit for bit but not in distribution. The histograms and
depth keep the whole array's macro-pixel indexing: the rows of the
macro-pixels not reported are zero (depth NaN, not valid).

Reported quantities
-------------------
With :math:`\eta` = PDP x fill factor, :math:`N` photons per pulse and
:math:`p` the traced power ratio of the macro-pixel (energy on its 16 pitch
cells over the transmitted energy),

.. math:: \mu = \eta\, N\, p = \eta\, \frac{P_\text{avg}}{f_\text{rep}}
          \frac{\lambda}{h c}\, p

is the detected signal photons per cycle on the macro-pixel (after PDP x fill
factor, before dead time), and :math:`b_i = \eta B_i + D_i` the detected
background plus dark rate of SPAD :math:`i` (:math:`B_i` the incident ambient
rate, :math:`D_i` the DCR), both at full bias. :func:`laser_power_for_signal`
inverts the first relation, so a scenario "one detected photon per cycle" is
set from the traced power ratio, never from a hand-tuned power.
"""

from __future__ import annotations

import dataclasses
import threading
import warnings
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from spadbase.constants import C_M_S
from spadbase.errors import ConfigError, check_range
from spadscan.chain import ChainParams, StageTimer, flux_from_response, run_chain
from spadscan.config import Config

if TYPE_CHECKING:
    from detector import Events, RunStats
    from optics import PhotonFlux
    from raycast import OpticalResponse
    from tdc import DepthEstimate, Histogram

__all__ = [
    "HALO_MACRO_PIXELS",
    "SIMULATED_SPADS",
    "STAGES",
    "HistogramResult",
    "check_histogram_inputs",
    "detected_background_cps",
    "detected_signal_photons_per_cycle",
    "detected_signal_photons_per_spad",
    "laser_power_for_signal",
    "reported_macro_pixel",
    "range_axis_m",
    "resolve_architectures",
    "run_histogram",
    "simulation_window",
    "trace_plane_response",
]

STAGES: tuple[str, ...] = ("raycast", "detector")
"""The random stages, in the order of their ``SeedSequence`` children."""

HALO_MACRO_PIXELS = 1
"""Macro-pixels simulated on every side of the reported one (the module notes)."""

SIMULATED_SPADS: tuple[str, ...] = ("macro_pixel", "array")
"""Values of ``run_histogram(spads=...)``: the reported macro-pixel and its halo, or all."""

# [spad] keys that may hold one value per SPAD (row-major); simulation_window slices them
_PER_SPAD_KEYS: tuple[str, ...] = ("dcr_cps", "pdp_relative")


# ----------------------------------------------------------------------------- validation
def resolve_architectures(architecture: str | Sequence[str]) -> tuple[str, ...]:
    """Architecture names of ``--architecture``: ``"all"``, one name or a sequence of names.

    Parameters
    ----------
    architecture : str or sequence of str
        ``"all"`` (every entry of ``tdc.ARCHITECTURES``, in registry order) or names.

    Returns
    -------
    tuple of str

    Raises
    ------
    ConfigError
        Naming ``--architecture`` and listing the valid names.
    """
    from tdc import ARCHITECTURES

    names = [architecture] if isinstance(architecture, str) else list(architecture)
    if names == ["all"]:
        return tuple(ARCHITECTURES)
    if not names:
        raise ConfigError("--architecture: no architecture given")
    for name in names:
        if name not in ARCHITECTURES:
            raise ConfigError(
                f"--architecture {name!r} is unknown; valid: all, {', '.join(ARCHITECTURES)}"
            )
    return tuple(dict.fromkeys(names))  # each once, in the order given


def check_histogram_inputs(
    config: Config, architecture: str | Sequence[str] = "all", n_cycles: int | None = None
) -> tuple[str, ...]:
    """Check what the config sections cannot check alone, before any work starts.

    The sections themselves already rejected unknown keys, wrong types, a window
    that is not a whole number of bins and a skew array of the wrong length
    (:func:`spadscan.config.resolve_config`). Here: the architecture names, the
    window against the laser period, a line laser the instrument can hold
    (``scan.pattern = "line"``), the target against the window and the number
    of cycles.

    Parameters
    ----------
    config : Config
        Resolved configuration.
    architecture : str or sequence of str
        ``"all"`` or architecture names.
    n_cycles : int, optional
        Laser cycles [-] [default: ``scan.cycles_per_position``].

    Returns
    -------
    tuple of str
        The architecture names, in order.

    Raises
    ------
    ConfigError
        One message naming the offending key or option.
    """
    from tdc import check_window_in_period

    names = resolve_architectures(architecture)
    check_window_in_period(config.tdc.window_s, config.laser.period_s)
    if config.scan.pattern == "line":  # the plane is lit by the scan's line laser
        from spadscan.build import check_line_illumination

        check_line_illumination(config)
    distance = config.target.distance_m
    max_range = C_M_S * config.tdc.window_s / 2.0
    if distance >= max_range:
        raise ConfigError(
            f"--distance-m / target.distance_m = {distance:g} m is beyond the histogram window: "
            f"tdc.window_s = {config.tdc.window_s:g} s holds ranges below {max_range:.4g} m"
        )
    tail_s = 2.0 * config.laser.pulse_fwhm_s + config.spad.output_pulse_width_s()
    if 2.0 * distance / C_M_S + tail_s > config.tdc.window_s:
        warnings.warn(
            f"the return from target.distance_m = {distance:g} m reaches past the end of "
            f"tdc.window_s = {config.tdc.window_s:g} s: its histogram peak is cut",
            stacklevel=2,
        )
    if n_cycles is not None:
        check_range("--cycles", n_cycles, 1)
    return names


# ----------------------------------------------------------------------------- stages
def trace_plane_response(config: Config, *, rng: np.random.Generator) -> OpticalResponse:
    """Trace the configured instrument looking at a Lambertian plane at ``target.distance_m``.

    The plane is lit as the scan would light it
    (:func:`spadscan.build.illumination_from_config`): by the line laser
    when ``scan.pattern = "line"`` (automotive), else by the laser's spot.

    Parameters
    ----------
    config : Config
        Receiver, galvo, laser beam, ``target`` (distance, reflectivity, tilt,
        offset, size) and ``numerics`` (rays, bounces, threads).
    rng : numpy.random.Generator
        The tracing stage's generator.

    Returns
    -------
    OpticalResponse
        Signal samples and background coupling per SPAD, truth per macro-pixel.
    """
    from raycast.brdf import lambertian
    from raycast.estimator import trace_position
    from raycast.scene import Scene, SceneObject
    from raycast.targets import plane_target
    from spadscan.build import illumination_from_config, instrument_from_config

    instrument = instrument_from_config(config)
    beam, tgt = instrument.beam, config.target
    plane: SceneObject = plane_target(
        tgt.distance_m,
        lambertian(tgt.reflectivity),
        origin=beam.origin,
        direction=beam.direction,
        tilt_rad=tgt.tilt_rad,
        offset_m=tgt.offset_m,
        size_m=tgt.size_m,
    )
    scene = Scene((plane,), threads=config.numerics.threads)
    return trace_position(
        scene,
        instrument,
        rays=config.numerics.rays,
        rng=rng,
        max_bounces=config.numerics.max_specular_bounces,
        illumination=illumination_from_config(config, instrument),
    )


def detected_background_cps(flux: PhotonFlux, config: Config) -> np.ndarray:
    r"""Detected background + dark rate of every SPAD at full bias, :math:`\eta B_i + D_i`.

    Parameters
    ----------
    flux : PhotonFlux
        ``background_rate_cps`` (incident, before fill factor and PDP) [1/s].
    config : Config
        ``spad`` section (PDP, fill factor, DCR).

    Returns
    -------
    (n_spad,) ndarray
        Rate of avalanche-triggering background carriers per SPAD [1/s].
    """
    spad = config.spad
    n_spad = flux.layout.n_spad
    return spad.detection_efficiency * np.asarray(
        flux.background_rate_cps, dtype=np.float64
    ) + spad.dcr_per_spad(n_spad)


def detected_signal_photons_per_spad(flux: PhotonFlux, config: Config) -> np.ndarray:
    r"""Detected signal photons per cycle on every SPAD, :math:`\eta N_i`.

    Parameters
    ----------
    flux : PhotonFlux
        Incident signal rates per SPAD [1/s].
    config : Config
        ``spad`` section (PDP x fill factor).

    Returns
    -------
    (n_spad,) ndarray
        After PDP x fill factor, before dead time [-].
    """
    return flux.signal_photons_per_cycle() * config.spad.detection_efficiency


def detected_signal_photons_per_cycle(flux: PhotonFlux, config: Config) -> np.ndarray:
    r"""Detected signal photons per cycle on every macro-pixel, :math:`\eta \sum_i N_i`.

    :func:`detected_signal_photons_per_spad` summed over the SPADs of each
    macro-pixel: an (n_macro,) array, after PDP x fill factor, before dead time [-].
    """
    return flux.layout.per_macro(detected_signal_photons_per_spad(flux, config))


def reported_macro_pixel(config: Config, response: OpticalResponse) -> int:
    """The macro-pixel a single-pixel run reports.

    Under the laser's spot, the one receiving most power. Under a line
    (``scan.pattern = "line"``) every row receives its share, and the largest
    of those Monte-Carlo estimates is biased high (the maximum of 30 noisy
    values: +35 +- 1 % at 3000 rays on the automotive preset, over 40 seeds
    against the line's range equation); so the row looking closest to the
    beam axis is reported instead (the lower index of a tie), whose estimate
    is unbiased (0.975 +- 0.024).
    """
    ratio = response.power_ratio_per_macro_pixel()
    if ratio.size <= 1:
        return 0
    if config.scan.pattern != "line":
        return int(np.argmax(ratio))
    from spadscan.build import instrument_from_config

    instrument = instrument_from_config(config)
    _o, d = instrument.macro_centre_rays
    # round so that the two rows straddling the axis tie exactly and argmax picks the first
    return int(np.argmax(np.round(d @ instrument.beam.direction, 12)))


# the reported macro-pixel of a response, per trace key (the geometry; building the
# instrument for it took 40 % of a 100-cycle run): the repeats of a sweep share a response
_reported: weakref.WeakKeyDictionary[OpticalResponse, dict[str, int]] = weakref.WeakKeyDictionary()
_reported_lock = threading.Lock()


def _reported_macro_pixel_cached(config: Config, response: OpticalResponse) -> int:
    """:func:`reported_macro_pixel`, remembered per response and trace key."""
    import json

    from spadscan.build import trace_key

    key = json.dumps(trace_key(config), sort_keys=True, default=str)
    with _reported_lock:
        known = _reported.get(response, {}).get(key)
    if known is not None:
        return known
    macro = reported_macro_pixel(config, response)
    with _reported_lock:
        _reported.setdefault(response, {})[key] = macro
    return macro


def laser_power_for_signal(
    config: Config,
    response: OpticalResponse,
    photons_per_cycle: float,
    macro_pixel: int | None = None,
) -> float:
    r"""Average laser power that gives ``photons_per_cycle`` detected signal photons.

    Parameters
    ----------
    config : Config
        ``laser`` (repetition rate, wavelength) and ``spad`` (PDP, fill factor).
    response : OpticalResponse
        The traced response; its power ratio does not depend on the laser power.
    photons_per_cycle : float
        Wanted detected signal photons per cycle on the macro-pixel, :math:`\mu` [-].
    macro_pixel : int, optional
        Macro-pixel [default: :func:`reported_macro_pixel`].

    Returns
    -------
    float
        ``laser.avg_power_w`` [W].

    Notes
    -----
    .. math:: P_\text{avg} = \frac{\mu\, f_\text{rep}\, h c / \lambda}{\eta\, p}

    with :math:`p` the traced power ratio of the macro-pixel (the module notes).
    """
    check_range("--signal-photons", photons_per_cycle, 0.0)
    ratio = response.power_ratio_per_macro_pixel()
    k = reported_macro_pixel(config, response) if macro_pixel is None else int(macro_pixel)
    p = float(ratio[k])
    eta = config.spad.detection_efficiency
    if photons_per_cycle == 0.0:
        return 0.0
    if not (p > 0.0 and eta > 0.0):
        raise ConfigError(
            f"--signal-photons {photons_per_cycle:g}: macro-pixel {k} receives no detectable "
            f"signal (traced power ratio {p:g}, spad.pdp x spad.fill_factor = {eta:g})"
        )
    laser = config.laser
    return photons_per_cycle * laser.rep_rate_hz * laser.photon_energy_j / (eta * p)


# ----------------------------------------------------------------------------- SPAD subset
@dataclass(frozen=True, eq=False)
class SimulationWindow:
    """The block of SPADs simulated for one macro-pixel, as a flux and SPAD parameters of its own.

    Attributes
    ----------
    flux : PhotonFlux
        The whole array's flux restricted to the block, on a layout of the
        block's size (rows of the block, row-major).
    spad : detector.SpadParams
        The SPAD parameters with every per-SPAD array sliced to the block.
    spads : (n,) ndarray of int64
        Index in the whole array of each SPAD of the block, ascending.
    macro_pixels : (m,) ndarray of int64
        Index in the whole array of each macro-pixel of the block, ascending.
    macro_pixel : int
        The reported macro-pixel's index on the block's layout.
    """

    flux: PhotonFlux
    spad: Any
    spads: np.ndarray
    macro_pixels: np.ndarray
    macro_pixel: int


def simulation_window(
    flux: PhotonFlux, spad: Any, macro_pixel: int, halo: int = HALO_MACRO_PIXELS
) -> SimulationWindow | None:
    """The macro-pixel ``macro_pixel`` and ``halo`` macro-pixels around it, cut out of the array.

    Parameters
    ----------
    flux : PhotonFlux
        Incident rates of the whole array (dense or row form).
    spad : detector.SpadParams
        The SPAD parameters of the whole array.
    macro_pixel : int
        The reported macro-pixel (index on ``flux.layout``).
    halo : int
        Macro-pixels kept on every side (clipped at the array's edges) [-].

    Returns
    -------
    SimulationWindow or None
        None when the block is the whole array, or when a ``[spad]`` value
        holds one entry per SPAD that this function does not know how to
        slice (the whole array is then simulated: never a wrong subset).

    Notes
    -----
    Every SPAD of the block keeps its incident rates, its DCR and its
    relative PDP; the crosstalk of its neighbours beyond the block is lost
    (the module notes bound it). A SPAD of the block has index
    ``(r - r_0) * w + (c - c_0)`` on the block's layout, with ``(r_0, c_0)``
    the block's first row and column and ``w`` its width: the order of the
    whole array is kept, so the row form's SPADs stay non-decreasing.

    Examples
    --------
    >>> import numpy as np
    >>> from optics import PhotonFlux
    >>> from raycast.sensor import SensorLayout
    >>> from spadscan.config import load_config, resolve_config
    >>> layout = SensorLayout(n_rows=120, n_cols=4, pitch_m=25e-6)
    >>> flux = PhotonFlux(layout, 0.0, 1e-10, np.zeros((480, 4)), np.ones(480), 1e-6)
    >>> spad = resolve_config(load_config("automotive")).spad
    >>> w = simulation_window(flux, spad, 14)
    >>> w.flux.layout.n_spad, w.macro_pixels.tolist(), w.macro_pixel
    (48, [13, 14, 15], 1)
    >>> simulation_window(flux, spad, 0).macro_pixels.tolist()  # clipped at the edge
    [0, 1]
    """
    from detector import effects

    layout = flux.layout
    n, size = layout.n_spad, layout.macro_size
    mr, mc = divmod(int(macro_pixel), layout.macro_cols)
    r0, r1 = max(0, mr - halo), min(layout.macro_rows, mr + halo + 1)
    c0, c1 = max(0, mc - halo), min(layout.macro_cols, mc + halo + 1)
    if (r0, r1, c0, c1) == (0, layout.macro_rows, 0, layout.macro_cols):
        return None
    rows = np.arange(r0 * size, r1 * size)
    cols = np.arange(c0 * size, c1 * size)
    spads = (rows[:, None] * layout.n_cols + cols[None, :]).ravel().astype(np.int64)
    sub_layout = dataclasses.replace(layout, n_rows=rows.size, n_cols=cols.size)
    sub_of = np.full(n, -1, dtype=np.int64)
    sub_of[spads] = np.arange(spads.size)

    # per-SPAD [spad] values sliced; any other value of one entry per SPAD: no subset
    changes: dict[str, Any] = {}
    for p in effects.params():
        value = getattr(spad, p.name)
        if not (p.per_value and isinstance(value, tuple) and len(value) == n and n > 1):
            continue
        if p.name not in _PER_SPAD_KEYS:
            return None
        changes[p.name] = tuple(value[i] for i in spads)
    sub_spad = dataclasses.replace(spad, **changes) if changes else spad
    gain, sub_gain = effects.photon_gain(spad, n), effects.photon_gain(sub_spad, spads.size)
    if gain is None or sub_gain is None:
        if gain is not sub_gain:
            return None  # an effect's per-SPAD gain this slicing does not reproduce
    elif not np.array_equal(gain[spads], sub_gain):
        return None  # an effect's per-SPAD gain this slicing does not reproduce
    if not np.array_equal(spad.dcr_per_spad(n)[spads], sub_spad.dcr_per_spad(spads.size)):
        return None

    bg = np.asarray(flux.background_rate_cps, dtype=np.float64)[spads]
    sig = np.asarray(flux.signal_rate_cps)
    if flux.row_spad is None:
        sub_flux = dataclasses.replace(
            flux, layout=sub_layout, signal_rate_cps=sig[spads], background_rate_cps=bg
        )
    else:
        row_spad = np.asarray(flux.row_spad, dtype=np.int64)
        keep = sub_of[row_spad] >= 0
        sub_flux = dataclasses.replace(
            flux,
            layout=sub_layout,
            t0_s=np.asarray(flux.t0_s, dtype=np.float64)[keep],
            signal_rate_cps=sig[keep],
            background_rate_cps=bg,
            row_spad=sub_of[row_spad[keep]],
        )
    macro = (np.arange(r0, r1)[:, None] * layout.macro_cols + np.arange(c0, c1)[None, :]).ravel()
    return SimulationWindow(
        flux=sub_flux,
        spad=sub_spad,
        spads=spads,
        macro_pixels=macro.astype(np.int64),
        macro_pixel=(mr - r0) * (c1 - c0) + (mc - c0),
    )


def _whole_array_view(
    window: SimulationWindow, n_macro: int, histograms: dict[str, Histogram],
    depth: dict[str, DepthEstimate], events: Events | None, layout: Any,
) -> tuple[dict[str, Histogram], dict[str, DepthEstimate], Events | None]:  # fmt: skip
    """The block's results on the whole array's indices: only the reported macro-pixel's rows.

    The other macro-pixels get zero counts and a NaN, invalid depth (their
    halo would be cut, so their histograms are not reported); the events get
    the SPAD indices of the whole array.
    """
    k_sub, k = window.macro_pixel, int(window.macro_pixels[window.macro_pixel])
    hists: dict[str, Histogram] = {}
    for name, h in histograms.items():
        counts = np.zeros((n_macro, h.counts.shape[1]), dtype=h.counts.dtype)
        counts[k] = h.counts[k_sub]
        hists[name] = dataclasses.replace(h, counts=counts)
    out_depth: dict[str, DepthEstimate] = {}
    for name, d in depth.items():
        fields: dict[str, Any] = {}
        for key in ("range_m", "time_s", "intensity", "valid", "snr"):
            sub = np.asarray(getattr(d, key))
            full = np.zeros(n_macro, dtype=bool) if sub.dtype == bool else np.full(n_macro, np.nan)
            full[k] = sub[k_sub]
            fields[key] = full
        out_depth[name] = dataclasses.replace(d, **fields)
    if events is not None:
        data = events.data.copy()
        data["spad"] = window.spads[data["spad"]]
        events = dataclasses.replace(events, data=data, layout=layout)
    return hists, out_depth, events


# ----------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class HistogramResult:
    """Everything one ``spadscan histogram`` run produced.

    Attributes
    ----------
    config : Config
        The resolved configuration.
    architectures : tuple of str
        Architectures run, in order.
    n_cycles : int
        Laser cycles simulated [-].
    seed : int
        Root seed; :data:`STAGES` gives the order of its children.
    macro_pixel : int
        Macro-pixel reported (the one receiving most signal power).
    response : OpticalResponse
        The traced optical response.
    flux : PhotonFlux
        Incident photon rates per SPAD.
    histograms : dict of str to Histogram
        One histogram per architecture (rows: every macro-pixel of the array;
        with ``spads="macro_pixel"`` only the reported one's row is filled).
    depth : dict of str to DepthEstimate
        One depth estimate per architecture (likewise; NaN and not valid for
        the macro-pixels not simulated).
    counts_by_cause : dict of str to int
        Avalanches of the SPADs simulated, by cause (signal, background, dark,
        afterpulse, crosstalk).
    stats : detector.RunStats
        Counters of the SPAD Monte-Carlo (of the SPADs simulated).
    events : detector.Events or None
        The avalanches, when kept (``keep_events=True``), with the array's SPAD indices.
    elapsed_s : dict of str to float
        Wall time per stage [s].
    simulated_spads : (n,) ndarray of int64
        The SPADs the Monte-Carlo ran (array indices; all of them with ``spads="array"``).
    """

    config: Config
    architectures: tuple[str, ...]
    n_cycles: int
    seed: int
    macro_pixel: int
    response: OpticalResponse
    flux: PhotonFlux
    histograms: dict[str, Histogram]
    depth: dict[str, DepthEstimate]
    counts_by_cause: dict[str, int]
    stats: RunStats
    events: Events | None
    elapsed_s: dict[str, float]
    simulated_spads: np.ndarray

    @property
    def distance_m(self) -> float:
        """Target distance from the exit pupil along the beam [m]."""
        return float(self.config.target.distance_m)

    @property
    def truth_range_m(self) -> float:
        """Traced range along the reported macro-pixel's centre ray [m]."""
        return float(self.response.truth.range_m[self.macro_pixel])

    @property
    def power_ratio(self) -> float:
        """Traced power ratio of the reported macro-pixel [-]."""
        return float(self.response.power_ratio_per_macro_pixel()[self.macro_pixel])

    @property
    def signal_photons_per_cycle(self) -> float:
        """Detected signal photons per cycle on the macro-pixel (before dead time) [-]."""
        return float(detected_signal_photons_per_cycle(self.flux, self.config)[self.macro_pixel])

    @property
    def background_cps(self) -> np.ndarray:
        """(16,) detected background + dark rate of each SPAD of the macro-pixel [1/s]."""
        mask = self.flux.layout.macro_of_spad == self.macro_pixel
        return detected_background_cps(self.flux, self.config)[mask]

    @property
    def background_cps_per_spad(self) -> float:
        """Mean detected background + dark rate per SPAD of the macro-pixel [1/s]."""
        return float(self.background_cps.mean())

    def to_dict(self) -> dict[str, Any]:
        """The JSON document of issue 4 (plus a few more keys)."""
        k = self.macro_pixel
        tdc = self.config.tdc
        mask = self.flux.layout.macro_of_spad == k
        archs: dict[str, Any] = {}
        for name in self.architectures:
            h, d = self.histograms[name], self.depth[name]
            r = float(d.range_m[k])
            archs[name] = {
                "histogram": h.counts[k],
                "range_m": r,
                "error_m": r - self.truth_range_m,
                "valid": bool(d.valid[k]),
                "intensity": float(d.intensity[k]),
                "snr": float(d.snr[k]),
                "time_s": float(d.time_s[k]),
                "method": d.method,
                "offset_s": h.offset_s,
                "counts_per_event": h.counts_per_event,
                "total_counts": int(h.counts[k].sum()),
            }
        laser = self.config.laser
        return {
            "config": self.config.to_dict(),
            "bin_s": tdc.bin_s,
            "n_bins": tdc.n_bins,
            "window_s": tdc.window_s,
            "period_s": laser.period_s,
            "cycles": self.n_cycles,
            "seed": self.seed,
            "macro_pixel": k,
            "flux": {
                "signal_photons_per_cycle": self.signal_photons_per_cycle,
                "background_cps_per_spad": self.background_cps_per_spad,
                "background_cps": self.background_cps,
                "incident_signal_photons_per_cycle": float(
                    self.flux.signal_photons_per_cycle()[mask].sum()
                ),
                "incident_background_cps_per_spad": float(
                    np.mean(self.flux.background_rate_cps[mask])
                ),
                "power_ratio": self.power_ratio,
                "power_ratio_std_error": float(self.response.signal_std_error[k]),
                "laser_avg_power_w": laser.avg_power_w,
                "detection_efficiency": self.config.spad.detection_efficiency,
            },
            "truth": {
                "distance_m": self.distance_m,
                "range_m": self.truth_range_m,
                "reflectivity": float(self.config.target.reflectivity),
            },
            "architectures": archs,
            "avalanches": {
                "total": int(sum(self.counts_by_cause.values())),
                **self.counts_by_cause,
            },
            "rays_traced": int(self.response.rays_traced),
            "elapsed_s": self.elapsed_s,
        }


# ----------------------------------------------------------------------------- composition
def run_histogram(
    config: Config,
    *,
    architecture: str | Sequence[str] = "all",
    n_cycles: int | None = None,
    seed: int = 0,
    response: OpticalResponse | None = None,
    keep_events: bool = False,
    spads: str = "macro_pixel",
) -> HistogramResult:
    """Histograms and depth of every architecture for one macro-pixel looking at a plane.

    Parameters
    ----------
    config : Config
        Resolved configuration (every section; ``target`` places the plane).
    architecture : str or sequence of str
        ``"all"`` or architecture names (``tdc.ARCHITECTURES``).
    n_cycles : int, optional
        Laser cycles [-] [default: ``scan.cycles_per_position``].
    seed : int
        Root seed of ``SeedSequence``; one child per stage of :data:`STAGES`.
    response : OpticalResponse, optional
        A response traced for this config's geometry (receiver, galvo, target
        distance, reflectivity, tilt) to reuse instead of tracing; the laser
        power, ambient, SPAD and TDC settings may differ, since the response
        does not depend on them.
    keep_events : bool
        Keep the avalanches in the result (memory grows with the cycles).
    spads : {"macro_pixel", "array"}
        Simulate the reported macro-pixel and its halo
        (:func:`simulation_window`; the module notes), or every SPAD of the
        array. The two draw different avalanches from one seed, with the same
        distribution on the reported macro-pixel; on an array of one
        macro-pixel (``lab``, ``tcspc``), or one the halo covers, they are the
        same run, bit for bit.

    Returns
    -------
    HistogramResult

    Notes
    -----
    After the trace, the chain of :func:`spadscan.chain.run_chain`: the
    avalanches are streamed chunk by chunk through ``detector.simulate_into``
    into one ``tdc.HistogramAccumulator``, which hands every chunk to every
    architecture: all of them see the same avalanches (docs/architecture.md,
    Baseline physics) and memory stays at one chunk. The depth uses
    ``tdc.depth_*`` with the ``ml`` template width taken from
    ``laser.pulse_fwhm_s`` (``docs/tdc.md``).
    """
    names = check_histogram_inputs(config, architecture, n_cycles)
    if spads not in SIMULATED_SPADS:
        raise ConfigError(f"spads = {spads!r} is unknown; valid: {', '.join(SIMULATED_SPADS)}")
    n = int(config.scan.cycles_per_position if n_cycles is None else n_cycles)
    trace_ss, detector_ss = np.random.SeedSequence(seed).spawn(len(STAGES))
    timer = StageTimer()
    with timer.stage("raycast", "lambertian plane"):
        if response is None:
            response = trace_plane_response(config, rng=np.random.default_rng(trace_ss))
    flux = flux_from_response(response, config, timer)
    macro = _reported_macro_pixel_cached(config, response)
    window = (
        simulation_window(flux, config.spad, macro, HALO_MACRO_PIXELS)
        if spads == "macro_pixel"
        else None
    )
    params = ChainParams.from_config(config)
    if window is not None:
        params = dataclasses.replace(params, spad=window.spad)
    chain = run_chain(
        flux if window is None else window.flux,
        params,
        names,
        n,
        np.random.default_rng(detector_ss),
        keep_events=keep_events,
        timer=timer,
    )
    assert chain.counts_by_cause is not None  # run_chain counts the causes by default
    histograms, depth, events = chain.histograms, chain.depth, chain.events
    if window is not None:
        histograms, depth, events = _whole_array_view(
            window, flux.layout.n_macro, histograms, depth, events, flux.layout
        )
    return HistogramResult(
        config=config,
        architectures=names,
        n_cycles=n,
        seed=seed,
        macro_pixel=macro,
        response=response,
        flux=flux,
        histograms=histograms,
        depth=depth,
        counts_by_cause=chain.counts_by_cause,
        stats=chain.stats,
        events=events,
        elapsed_s=chain.elapsed_s,
        simulated_spads=(
            np.arange(flux.layout.n_spad, dtype=np.int64) if window is None else window.spads
        ),
    )


def range_axis_m(hist: Histogram) -> np.ndarray:
    """(n_bins + 1,) bin edges as range, the architecture's offset removed, c (t - off) / 2 [m]."""
    edges = hist.bin_s * np.arange(hist.n_bins + 1) - hist.offset_s
    return C_M_S * edges / 2.0
