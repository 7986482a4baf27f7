r"""Calibration of runs that are not one plane, one macro-pixel and raw counts (issue 13).

:func:`spadscan.calibrate.build_models` hands every other run here, and gets back one
:class:`~spadscan.calibrate.RunModel` per macro-pixel it holds; the fit, the candidates and the
gain then treat each as a run of its own, with the nuisances (``s_sig``, ``s_bg``, ``t_off``) and
every effect shared over all of them (docs/calibration.md, "Scene runs, several macro-pixels,
processed values").

- **Scene runs** (``scene`` + ``pose``, the TMF8820 captures): the run's scene
  (:func:`spadscan.scenes.load_scene`, loaded once per scene file) is traced once per run from
  its pose with the instrument's illumination (:func:`spadscan.build.illumination_from_config`:
  the flash of ``laser.illumination_fov_*``), as ``benchmarks/bench_tmf8820_reproduction.py``
  renders the captures. The one trace holds every macro-pixel's response.
- **Several macro-pixels** (a ``[n_macro, n_bins]`` histogram): one model per macro-pixel
  ``k`` on row ``k``, named ``RUN.mpK``, sharing the run's trace (``solve_macro_pixel`` picks
  macro-pixel ``k`` of it). Each row is its own data; nothing is summed.
- **Processed values** (``counts_kind = "processed"``, the WISC IRFs): see
  :class:`ProcessedRunModel`.

:func:`group_predictions` folds ``spadscan predict``'s per-model entries back into one entry
per measured run, with per-macro-pixel lists of the peak and bias fields (issue 12's JSON).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import stats

from spadbase.errors import ConfigError
from spadscan.calibrate import RunModel

if TYPE_CHECKING:
    from raycast.response import OpticalResponse
    from spadscan.config import Config
    from spadscan.measurement import Measurement, Run

__all__ = [
    "ProcessedRunModel",
    "SceneRunModel",
    "group_predictions",
    "macro_pixel_run",
    "processed_variance",
    "run_models",
    "trace_scene_response",
]

MACRO_SEP = ".mp"
"""A model of macro-pixel k of run R is named ``R.mpK`` (a file name and a run name alike)."""


def macro_pixel_run(run: Run, k: int) -> Run:
    """Row ``k`` of a several-macro-pixel run as a one-macro-pixel run ``RUN.mpK``.

    >>> import numpy as np
    >>> from spadscan.measurement import Run
    >>> r = Run(name="c", architecture="multi_event", n_cycles=10, bin_s=1e-10,
    ...         histogram=np.arange(6).reshape(2, 3))
    >>> s = macro_pixel_run(r, 1)
    >>> s.name, s.histogram.tolist(), s.attrs["macro_pixel"], s.attrs["parent_run"]
    ('c.mp1', [3, 4, 5], 1, 'c')
    """
    hist = np.asarray(run.histogram)
    if hist.ndim == 1:
        return run
    ref = run.reference_histogram
    return dataclasses.replace(
        run,
        name=f"{run.name}{MACRO_SEP}{k}",
        histogram=hist[k],
        reference_histogram=ref,
        attrs={**run.attrs, "macro_pixel": k, "parent_run": run.name},
    )


def trace_scene_response(
    measurement: Measurement,
    run: Run,
    config: Config,
    *,
    rng: np.random.Generator,
    scenes: dict[str, Any],
) -> OpticalResponse:
    """The run's scene traced from its pose: every macro-pixel's response in one trace.

    ``x_scene = R x_inst + t`` with ``R, t`` the pose's upper 3 x 4 (the instrument looks
    along its +z); the laser lights the scene as ``spadscan histogram`` does
    (:func:`spadscan.build.illumination_from_config`). ``scenes`` caches the loaded scenes
    by path.
    """
    from raycast.estimator import trace_position
    from raycast.geometry import Pose
    from spadscan.build import illumination_from_config, instrument_from_config
    from spadscan.scenes import load_scene

    where = f"{measurement.label}: run {run.name!r}"
    spec = measurement.scene_path(run)
    if spec is None:
        raise ConfigError(f"{where}: not a scene run")
    key = str(spec)
    if key not in scenes:
        try:
            scenes[key] = load_scene(spec, threads=config.numerics.threads)
        except Exception as exc:  # a scene the file names but that does not load
            raise ConfigError(f"{where}: scene {run.scene!r}: {exc}") from None
    if run.pose is None:
        raise ConfigError(f"{where}: a scene run needs a pose")
    p = np.asarray(run.pose, dtype=np.float64).reshape(4, 4)
    instrument = instrument_from_config(config)
    return trace_position(
        scenes[key].scene,
        instrument,
        rays=config.numerics.rays,
        rng=rng,
        max_bounces=config.numerics.max_specular_bounces,
        illumination=illumination_from_config(config, instrument),
        pose=Pose(p[:3, :3], p[:3, 3]),
    )


def run_models(
    measurement: Measurement,
    run: Run,
    config: Config,
    *,
    seed: int,
    traced: dict[str, Any],
    scenes: dict[str, Any],
) -> list[RunModel]:
    """The models of one run that is a scene, several macro-pixels or processed values.

    Parameters
    ----------
    measurement, run, config
        The file, the run and its resolved config (``Measurement.run_config``, rays set).
    seed : int
        Seed of the traces: trace ``i`` of the calibration (``len(traced)``) uses
        ``SeedSequence([seed, i])``, as the plane runs of ``build_models``.
    traced : dict
        Geometry key -> traced response, shared with ``build_models`` (plane runs of the same
        geometry are traced once; a scene run's key is its name and pose).
    scenes : dict
        Loaded scenes by path.

    Returns
    -------
    list of RunModel
        One per macro-pixel (one for a 1-d histogram).
    """
    import json

    from spadscan.build import trace_key
    from spadscan.calibrate import macro_of
    from spadscan.histogram import trace_plane_response

    geometry = json.dumps(trace_key(config), sort_keys=True, default=str)  # as build_models

    rng = np.random.default_rng(np.random.SeedSequence([seed, len(traced)]))
    if run.scene is not None:
        pose = np.asarray(run.pose if run.pose is not None else [], dtype=np.float64)
        key = f"scene:{run.scene}:{pose.tobytes().hex()}:{geometry}"
        if key not in traced:
            traced[key] = trace_scene_response(measurement, run, config, rng=rng, scenes=scenes)
    else:
        key = geometry
        if key not in traced:
            traced[key] = trace_plane_response(config, rng=rng)
    response = traced[key]
    cls: type[RunModel] = RunModel
    if run.counts_kind == "processed":
        cls = ProcessedRunModel
    elif run.scene is not None:
        cls = SceneRunModel
    hist = np.asarray(run.histogram)
    if hist.ndim == 1:
        macro = macro_of(run, config, response)
        return [cls(run=run, config=config, response=response, macro=macro)]
    n_macro = int(response.power_ratio_per_macro_pixel().size)
    if hist.shape[0] != n_macro:
        raise ConfigError(
            f"{measurement.label}: run {run.name!r}: histogram has {hist.shape[0]} macro-pixels, "
            f"the instrument {n_macro}"
        )
    return [
        cls(run=macro_pixel_run(run, k), config=config, response=response, macro=k)
        for k in range(hist.shape[0])
    ]


@dataclasses.dataclass
class SceneRunModel(RunModel):
    """A macro-pixel of a scene run: as :class:`RunModel`, its return time from the data.

    A scene has no one target distance; the residual stacks aligned on the return
    (``residual_structure``) use the measured histogram's largest bin instead.
    """

    @property
    def return_s(self) -> float:
        k = int(np.argmax(self.counts))
        return float(self.run.t0_s + (k + 0.5) * self.run.bin_s)


# ----------------------------------------------------------------------------- processed values
def processed_variance(h: np.ndarray) -> np.ndarray:
    r"""Per-bin variance of a processed histogram, estimated from its own roughness.

    Processed values (scaled, summed, background-subtracted and clipped at zero) carry no
    count statistics, so the variance is estimated from the data: the successive-difference
    (von Neumann 1941) estimator, :math:`\hat\sigma_k^2 = (h_{k-1} - 2 h_k + h_{k+1})^2 / 6`
    (exact in expectation for independent noise of one variance on a curve that is locally
    linear), fitted over the bins with a value as :math:`V_k = a + b\, h_k` by least squares
    (a Poisson-like part that grows with the value and a floor), both clipped to at least
    1e-3 of the mean estimate. Where the curve is not locally linear (the peak) its curvature
    enters the estimate, so :math:`V` is an upper bound there: the statistic is conservative.
    Exact zeros (clipped) get the floor ``a``.

    >>> h = 0.3 * np.random.default_rng(0).poisson(np.linspace(50.0, 500.0, 2000))
    >>> v = processed_variance(h)  # the truth: V = 0.3 h
    >>> v.shape, bool(np.all(v > 0)), round(float((v[-1] - v[0]) / (h[-1] - h[0])), 1)
    ((2000,), True, 0.3)
    """
    h = np.asarray(h, dtype=np.float64)
    d2 = np.zeros_like(h)
    d2[1:-1] = (h[:-2] - 2.0 * h[1:-1] + h[2:]) ** 2 / 6.0
    ok = np.zeros(h.size, dtype=bool)
    ok[1:-1] = (h[:-2] > 0) & (h[1:-1] > 0) & (h[2:] > 0)
    if ok.sum() < 3:
        ok[1:-1] = True
    x, y = h[ok], d2[ok]
    a_mat = np.column_stack([np.ones_like(x), x])
    (a, b), *_ = np.linalg.lstsq(a_mat, y, rcond=None)
    floor = 1e-3 * max(float(np.mean(y)), 1e-12)
    a, b = max(float(a), floor), max(float(b), 0.0)
    return np.asarray(a + b * np.clip(h, 0.0, None))


@dataclasses.dataclass
class ProcessedRunModel(RunModel):
    r"""A run of processed values: Gaussian statistic with a variance estimated from the data.

    What the fit assumes (docs/calibration.md): independent Gaussian errors with the variance
    of :func:`processed_variance`, so the statistic is
    :math:`D = \sum_k (h_k - \mu_k)^2 / V_k` (``-2 ln L`` up to a constant, ``errordef = 1``
    holds). Clipped zeros count as observed zeros: the model is >= 0, so it is penalised only
    for light where the data have none (the clipped truth was at or below zero). The model's
    scale: processed values have no count unit, so :math:`\mu` is the expected histogram
    times one fixed factor ``unit``, chosen once so that the believed model (nuisances at 1,
    no effect) has the data's integral; ``s_sig`` is then relative to that. The goodness of
    fit's p-value is **indicative only**: the variance is an estimate (upper bound at the
    peak) and processed bins need not be independent.
    """

    unit: float = 0.0
    variance: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def _ensure(self) -> None:
        if self.variance is None:
            self.variance = processed_variance(self.counts)
        if self.unit <= 0.0:
            mu = super().expected({"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0})
            total = float(np.sum(mu))
            if not total > 0.0:
                raise ConfigError(
                    f"run {self.run.name!r}: the believed model has no light in the histogram"
                )
            self.unit = float(np.sum(np.clip(self.counts, 0.0, None))) / total

    def expected(
        self, nuisance: Mapping[str, float], effects: Sequence[tuple[str, Mapping[str, Any]]] = ()
    ) -> np.ndarray:
        """The expected histogram in the data's units (``unit`` times the counts model)."""
        self._ensure()
        return self.unit * super().expected(nuisance, effects)

    def variance_of(self, mu: np.ndarray) -> np.ndarray:
        """The per-bin variance (data-estimated, not the model's)."""
        self._ensure()
        assert self.variance is not None
        return self.variance

    def gof_of(self, mu: np.ndarray) -> tuple[float, int, float]:
        """(chi2, dof, indicative p-value) over all bins."""
        c2 = float(np.sum((self.counts - mu) ** 2 / self.variance_of(mu)))
        dof = int(self.counts.size)
        return c2, dof, float(stats.chi2.sf(c2, dof))


# ----------------------------------------------------------------------------- predict's JSON
_PER_MACRO = ("peak_bin_measured", "peak_bin_predicted", "range_bias_m")


def group_predictions(doc: dict[str, Any]) -> dict[str, Any]:
    """``predict``'s per-model entries folded into one entry per measured run.

    The macro-pixel models ``RUN.mp0 ...`` of a run become one entry ``RUN`` whose
    ``statistic`` and ``dof`` are their sums (its ``p_value`` from them) and whose peak and
    bias fields are lists over the macro-pixels (issue 12). One-macro-pixel runs pass as
    they are.

    >>> d = {"runs": [{"name": "a.mp0", "statistic": 1.0, "dof": 2, "p_value": 0.6,
    ...                "peak_bin_measured": 3, "peak_bin_predicted": 4, "range_bias_m": 0.1},
    ...               {"name": "a.mp1", "statistic": 3.0, "dof": 2, "p_value": 0.2,
    ...                "peak_bin_measured": 5, "peak_bin_predicted": 5, "range_bias_m": 0.0}],
    ...      "total": {}}
    >>> r = group_predictions(d)["runs"][0]
    >>> r["name"], r["statistic"], r["dof"], r["peak_bin_measured"]
    ('a', 4.0, 4, [3, 5])
    """
    out: list[dict[str, Any]] = []
    groups: dict[str, dict[str, Any]] = {}
    for r in doc["runs"]:
        name = str(r["name"])
        parent, sep, tail = name.rpartition(MACRO_SEP)
        if not sep or not tail.isdigit():
            out.append(r)
            continue
        g = groups.get(parent)
        if g is None:
            g = {"name": parent, "statistic": 0.0, "dof": 0, **{k: [] for k in _PER_MACRO}}
            groups[parent] = g
            out.append(g)
        g["statistic"] += float(r["statistic"])
        g["dof"] += int(r["dof"])
        for k in _PER_MACRO:
            g[k].append(r[k])
    for g in groups.values():
        g["p_value"] = float(stats.chi2.sf(g["statistic"], max(g["dof"], 1)))
    return {**doc, "runs": out}
