r"""The fitting engine of ``spadscan calibrate``: Gauss-Newton on deviance residuals, in processes.

Every statistic of :func:`spadscan.calibrate.deviance` is a sum of squares
:math:`D = \sum_k r_k^2` of per-cell residuals (:func:`residuals`):

- counts (Poisson, or multinomial with the no-conversion cell): the deviance
  residuals :math:`r_k = \mathrm{sign}(n_k - \mu_k)\sqrt{2[n_k \ln(n_k/\mu_k) - (n_k - \mu_k)]}`
  (McCullagh & Nelder, *Generalized Linear Models*, 2nd ed. 1989, sec. 2.4.3);
- ``sst``: :math:`r = L^{-1} (D n - D \mu)`, :math:`D` the differencing
  (``expected.noise.sst_difference``) and :math:`L L^T` the chain covariance of the
  differenced histogram at the believed config (``RunModel.prepare_sst``; a run
  model without it: :math:`(n_k - \mu_k)/\sqrt{V_k}`);
- each trace scale's Gaussian prior: :math:`(\epsilon_g - 1)/\sigma_g`
  (``spadscan.calibrate.trace_priors``).

So the fit is a bounded non-linear least-squares problem, solved by
``scipy.optimize.least_squares`` (trust-region reflective, Branch, Coleman & Li,
SIAM J. Sci. Comput. 21, 1 (1999)). Its Gauss-Newton steps use the Jacobian
:math:`J = \partial r / \partial \theta`, which for these likelihoods is the
Fisher scoring step, exact to first order at the minimum: it needs a few
iterations of :math:`1 + k` evaluations each (forward differences), where
Migrad's numerical gradients and its variable-metric Hessian needed several
times more (docs/calibration.md, Speed). The parameter covariance is the inverse
of the Gauss-Newton matrix,
:math:`C = (J^T J)^{-1}` (:math:`\tfrac12 \partial^2 D / \partial\theta^2` to first order:
the Cramér-Rao bound, what Hesse estimates with ``errordef = 1``).

The :math:`k` columns of each Jacobian are independent model evaluations: with
``workers > 1`` they run in forked processes (:class:`Evaluator`), a column of a
trace scale only for that trace's runs (the others' rows are exactly zero), and a
step's single point split over the processes by runs. Independent fits (the
candidates of a selection step and their joint refits, :func:`map_fits`) run at once
in threads of this process, all their evaluations the same processes' tasks. Each
evaluation is a pure function of its parameter values, so the numbers are the same
for any number of workers (tested).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from spadscan.calibrate import Fit, RunModel

__all__ = [
    "Evaluator",
    "active_evaluator",
    "least_squares_fit",
    "map_fits",
    "one_blas_thread",
    "parallel",
    "residuals",
    "scan_starts",
]

FTOL = 1e-6
"""The trust region's ``ftol``: a fit stops when a step lowers the statistic by less than
this share of it (with scipy's other conditions, ``xtol = 1e-5``, ``gtol = 1e-8``)."""

_BAD = 1e6
"""Residual given to every cell of a run the simulator refuses (outside the model's domain)."""


def residuals(model: RunModel, mu: np.ndarray) -> np.ndarray:
    r"""Per-cell residuals whose squares sum to :func:`spadscan.calibrate.deviance`.

    Parameters
    ----------
    model : RunModel
    mu : (n_bins,) ndarray
        Expected counts (for ``sst``: after :meth:`RunModel.expected`, whose model
        variance the residual uses).

    Returns
    -------
    ndarray
        ``n_bins`` residuals, plus the no-conversion cell for one conversion per cycle.

    Examples
    --------
    >>> import numpy as np
    >>> n, mu = np.array([3.0, 0.0, 5.0]), np.array([2.0, 1.0, 5.0])
    >>> d = 2 * np.sum(np.where(n > 0, n * np.log(np.where(n > 0, n, 1) / mu), 0) - (n - mu))
    >>> r = _deviance_residuals(n, mu)
    >>> bool(np.isclose(np.sum(r**2), d)), float(r[2])
    (True, 0.0)
    """
    n = model.counts
    custom = getattr(model, "variance_of", None)  # processed values (calibrate_scene)
    if custom is not None:
        return np.asarray((n - mu) / np.sqrt(custom(mu)), dtype=np.float64)
    if model.run.architecture == "sst":
        white = getattr(model, "sst_whitener", None)
        if white is not None:  # the differenced histogram, whitened (RunModel.prepare_sst)
            from scipy.linalg import solve_triangular

            d = np.diff(n - mu, prepend=0.0)
            merge = getattr(model, "sst_merge", None)
            d = d if merge is None else merge @ d
            return np.asarray(solve_triangular(white, d, lower=True), dtype=np.float64)
        var = model.cache.get("sst_var")
        var = np.maximum(mu, 1.0) if var is None else var
        return np.asarray((n - mu) / np.sqrt(var), dtype=np.float64)
    mu = np.maximum(mu, 1e-12)
    if model.one_per_cycle:
        n = np.append(n, max(model.n_cycles - n.sum(), 0.0))
        mu = np.append(mu, max(model.n_cycles - mu.sum(), 1e-12))
    return _deviance_residuals(n, mu)


def _deviance_residuals(n: np.ndarray, mu: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(n > 0, n * np.log(np.where(n > 0, n, 1.0) / mu), 0.0)
    d = np.maximum(2.0 * (t - (n - mu)), 0.0)
    return np.asarray(np.sign(n - mu) * np.sqrt(d), dtype=np.float64)


def _n_cells(model: RunModel) -> int:
    """The length of :func:`residuals` of ``model`` (the same branches)."""
    if getattr(model, "variance_of", None) is not None:
        return int(model.run.histogram.shape[-1])
    white = getattr(model, "sst_whitener", None)
    if model.run.architecture == "sst" and white is not None:
        return int(white.shape[0])
    return int(model.run.histogram.shape[-1]) + (1 if model.one_per_cycle else 0)


def evaluate_point(
    models: Sequence[RunModel],
    effects: Sequence[tuple[str, Mapping[str, Any]]],
    values: Mapping[str, float],
    runs: Sequence[int] | None = None,
    with_prior: bool = True,
) -> tuple[np.ndarray, list[float]]:
    r"""All runs' residuals (concatenated) and each run's statistic at ``values``; then one
    residual :math:`(\epsilon_g - 1)/\sigma_g` per trace scale in ``values`` (its
    Gaussian prior, ``spadscan.calibrate.trace_priors``), in no run's statistic.

    ``runs``: only these runs (indices into ``models``, in order), then every prior
    residual (none with ``with_prior=False``)."""
    from spadscan.calibrate import split_values, trace_priors

    nuis, eff = split_values(values, effects)
    prior = [(float(values[k]) - 1.0) / sg for k, sg in trace_priors(models).items() if k in values]
    prior = prior if with_prior else []
    parts, per_run = [], []
    for m in models if runs is None else [models[i] for i in runs]:
        try:
            r = residuals(m, m.expected(nuis, eff))
            if not np.all(np.isfinite(r)):
                raise FloatingPointError
        except Exception:  # a value the simulator refuses: outside the model's domain
            r = np.full(_n_cells(m), _BAD)
        parts.append(r)
        per_run.append(float(np.sum(r**2)))
    parts.append(np.asarray(prior, dtype=np.float64))
    return np.concatenate(parts), per_run


# ----------------------------------------------------------------------------- processes
_WORKER_MODELS: list[Any] = []


def _worker_eval(
    task: tuple[int, Any, dict[str, float], tuple[int, ...] | None, bool],
) -> tuple[np.ndarray, list[float]]:
    key, effects, values, runs, with_prior = task
    return evaluate_point(_WORKER_MODELS[key], effects, values, runs, with_prior)


def _run_stats(
    models: Sequence[RunModel],
    effects: Sequence[tuple[str, Mapping[str, Any]]],
    values: Mapping[str, float],
    runs: Sequence[int],
) -> list[float]:
    from spadscan.calibrate import run_statistics, split_values

    nuis, eff = split_values(values, effects)
    return run_statistics([models[i] for i in runs], nuis, eff)


def _worker_stats(task: tuple[int, Any, dict[str, float], tuple[int, ...]]) -> list[float]:
    key, effects, values, runs = task
    return _run_stats(_WORKER_MODELS[key], effects, values, runs)


class Evaluator:
    """Evaluates parameter points of one set of runs, in ``workers`` forked processes.

    The processes are forked when the evaluator is made, so they inherit the runs
    (traces, fluxes, cached chain solutions) without pickling; a task sends only
    effect names and parameter values. ``workers = 1``: everything in this process.
    """

    def __init__(self, models: Sequence[RunModel], workers: int = 1) -> None:
        self.models = list(models)
        self.workers = max(int(workers), 1)
        self._pool: Any = None
        self._key = -1
        if self.workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            for m in self.models:
                m.base_flux()  # made once here, inherited by every worker
            _WORKER_MODELS.append(self.models)
            self._key = len(_WORKER_MODELS) - 1
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("fork"),
                initializer=_worker_start,
                initargs=(os.getpid(),),
            )

    def covers(self, models: Sequence[RunModel]) -> bool:
        """Whether ``models`` are this evaluator's runs (the same objects, in order)."""
        return len(models) == len(self.models) and all(
            a is b for a, b in zip(models, self.models, strict=True)
        )

    def many(
        self,
        effects: Sequence[tuple[str, Mapping[str, Any]]],
        points: Sequence[Mapping[str, float]],
        runs: Sequence[Sequence[int] | None] | None = None,
    ) -> list[tuple[np.ndarray, list[float]]]:
        """Residuals and per-run statistics at each point, in order (``runs``: per point the
        runs to evaluate, None for all; :func:`evaluate_point`).

        With workers, fewer points than workers (a trust-region step's one point) are each
        split into one task per worker over consecutive runs, joined in run order: the
        same numbers, every run's residuals computed alone. In this process only without
        workers: with them this process's runs are never evaluated by a fit, so the fits
        that :func:`map_fits` runs in threads never touch them at once.
        """
        sub = (
            [None] * len(points)
            if runs is None
            else [None if r is None else tuple(r) for r in runs]
        )
        if self._pool is None or not points:
            return [
                evaluate_point(self.models, effects, p, r) for p, r in zip(points, sub, strict=True)
            ]
        eff = tuple((n, dict(v)) for n, v in effects)
        tasks: list[tuple[int, Any, dict[str, float], tuple[int, ...] | None, bool]] = []
        pieces: list[int] = []  # tasks per point
        n_split = self.workers if len(points) < self.workers else 1
        for p, r in zip(points, sub, strict=True):
            every = list(range(len(self.models))) if r is None else list(r)
            chunks = [
                c for c in np.array_split(np.asarray(every, dtype=np.int64), n_split) if c.size
            ]
            if len(chunks) < 2:
                tasks.append((self._key, eff, dict(p), r, True))
                pieces.append(1)
                continue
            for i, c in enumerate(chunks):
                last = i == len(chunks) - 1  # the priors' residuals once, at the end
                tasks.append((self._key, eff, dict(p), tuple(int(x) for x in c), last))
            pieces.append(len(chunks))
        done = list(self._pool.map(_worker_eval, tasks))
        out, at = [], 0
        for n in pieces:
            part = done[at : at + n]
            at += n
            if n == 1:
                out.append(part[0])
            else:
                out.append((np.concatenate([x[0] for x in part]), [v for x in part for v in x[1]]))
        return out

    def run_statistics(
        self,
        effects: Sequence[tuple[str, Mapping[str, Any]]],
        points: Sequence[Mapping[str, float]],
        runs: Sequence[Sequence[int]],
    ) -> list[list[float]]:
        """Per point, the statistic of each run in ``runs`` (``spadscan.calibrate.
        run_statistics``: inf where the simulator refuses the values), one task per point."""
        if self._pool is None or len(points) < 2:
            return [
                _run_stats(self.models, effects, p, r) for p, r in zip(points, runs, strict=True)
            ]
        eff = tuple((n, dict(v)) for n, v in effects)
        tasks = [(self._key, eff, dict(p), tuple(r)) for p, r in zip(points, runs, strict=True)]
        return list(self._pool.map(_worker_stats, tasks))

    def close(self) -> None:
        """End the worker processes."""
        if self._pool is not None:
            from spadscan.workers import stop_workers

            stop_workers(self._pool)
            self._pool = None
            _WORKER_MODELS[self._key] = []


_ACTIVE: list[Evaluator] = []
_IN_WORKER = [False]


def active_evaluator(models: Sequence[RunModel]) -> Evaluator:
    """The evaluator of :func:`parallel` when it covers ``models``, else a serial one
    (always serial inside a worker: no pool of pools)."""
    if not _IN_WORKER[0]:
        for ev in reversed(_ACTIVE):
            if ev.covers(models):
                return ev
    return Evaluator(models, 1)


def map_fits(
    func: Callable[..., Any], items: Sequence[tuple[Any, ...]], models: Sequence[RunModel]
) -> list[Any]:
    """``[func(models, *it) for it in items]``, the fits run together over the workers.

    Independent fits (the candidates of one selection step, their joint refits) run at
    once, one thread of this process each, and every model evaluation of every fit is a
    task of the worker processes (:meth:`Evaluator.many`): the workers take the tasks of
    all fits in turn, so neither waits while the other finishes a long fit (the
    dead-time swap's refit of a wrong model took half a step's CPU), and the last fit's
    Jacobian columns are shared. The threads only steer (the trust region's small
    linear algebra); every fit is a pure function of its arguments, so the list is the
    same as in one process.
    """
    ev = active_evaluator(models)
    if ev._pool is None or len(items) < 2:
        return [func(models, *it) for it in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=len(items)) as threads:
        return list(threads.map(lambda it: func(models, *it), items))


def screen_candidate(
    models: Sequence[RunModel], name: str, base: Fit, structure: Mapping[str, Any]
) -> Any:
    """:func:`spadscan.calibrate.fit_candidate` with the models first (for :func:`map_fits`)."""
    from spadscan.calibrate import fit_candidate

    return fit_candidate(name, models, base, structure)


def joint_variant(models: Sequence[RunModel], c: Any, base: Fit, effects: Any) -> Any:
    """:func:`spadscan.calibrate.refit_variant` with the models first (for :func:`map_fits`)."""
    from spadscan.calibrate import refit_variant

    return refit_variant(c, models, base, effects)


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Inside the block BLAS/LAPACK run on one thread (``threadpoolctl``); restored after.

    A calibration's linear algebra is small and many times repeated: the trust region's
    SVD of the Jacobian (3330 x 15 on a 10-run file), the Cholesky factors of the
    goodness of fit (``expected.noise.chi2_test``, 332 x 332 on ``sst``), the detection
    limits' ``lstsq``. OpenBLAS's default threads (one per core) wait for a core under
    load: the SVD took 150 ms of CPU on two threads at load 10 against 1.5 ms on one,
    the Cholesky 0.4 s wall (docs/calibration.md, Speed). The ``calibrate`` and
    ``predict`` commands and :func:`spadscan.calibrate.calibrate` /
    :func:`spadscan.calibrate.predict` run inside it; worker processes forked inside
    inherit the limit and set it again as they start (:func:`_worker_start`). Nested
    blocks are fine (each restores what it found).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _worker_start(parent_pid: int) -> None:
    """Initializer of the evaluator's workers: ``spadscan.workers.worker_init``, then one
    BLAS thread for the process's life (as :func:`one_blas_thread`)."""
    from threadpoolctl import threadpool_limits

    from spadscan.workers import worker_init

    worker_init(parent_pid)
    _IN_WORKER[0] = True
    threadpool_limits(limits=1, user_api="blas")


@contextmanager
def parallel(models: Sequence[RunModel], workers: int) -> Iterator[Evaluator]:
    """Fits over ``models`` inside the block evaluate their Jacobians in ``workers`` processes."""
    ev = Evaluator(models, workers)
    _ACTIVE.append(ev)
    try:
        yield ev
    finally:
        _ACTIVE.remove(ev)
        ev.close()


def default_workers() -> int:
    """Two processes where two cores are available (the machine this was measured on)."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(2, int(n or 1)))


# ----------------------------------------------------------------------------- the fit
def least_squares_fit(
    models: Sequence[RunModel],
    effects: Sequence[tuple[str, Mapping[str, Any]]],
    init: Mapping[str, float],
    limits: Mapping[str, tuple[float | None, float | None]],
    scales: Mapping[str, float],
    fix: Sequence[str] = (),
    progress: Callable[[], Any] | None = None,
) -> Fit:
    r"""Minimise :math:`D = \sum r^2` over the free parameters (module notes).

    Parameters
    ----------
    models : sequence of RunModel
    effects : sequence of (name, values)
        As :func:`spadscan.calibrate.fit`.
    init : mapping
        Every parameter's start, by key.
    limits : mapping
        key -> (low, high), None for open.
    scales : mapping
        key -> typical size of a step (an error estimate): the fit works in
        :math:`u = (\theta - \theta_0) / s`, so that every coordinate is of order one,
        and differentiates forwards with a step of :math:`0.01\, s` (first Jacobian),
        then :math:`0.003\, s`. A positive parameter whose limits span two decades or
        more is fitted in :math:`u = \ln(\theta/\theta_0) / 0.05` instead.
    fix : sequence of str
        Keys held at their start.
    progress : callable, optional
        Called after each model evaluation.

    Returns
    -------
    Fit
        ``errors`` from :math:`(J^T J)^{-1}`; ``valid`` when scipy reports convergence.
    """
    from scipy.optimize import least_squares

    from spadscan.calibrate import TRACE_SCALE, Fit, split_values

    ev = active_evaluator(models)
    keys = list(init)
    free = [k for k in keys if k not in fix]
    x0 = np.array([float(init[k]) for k in free])
    s = np.array([float(scales[k]) for k in free])
    lo = np.array([(-np.inf if limits[k][0] is None else limits[k][0]) for k in free], dtype=float)
    hi = np.array([(np.inf if limits[k][1] is None else limits[k][1]) for k in free], dtype=float)
    x0 = np.clip(x0, lo, hi)
    # a positive parameter whose limits span two decades or more (a lifetime) is fitted
    # in its logarithm: u = ln(x / x0) / 0.05, a unit of u a 5 % change
    log = (lo > 0) & np.isfinite(hi) & (hi >= 100 * np.where(lo > 0, lo, 1.0))
    s = np.where(log, 0.05, s)
    base = {k: float(init[k]) for k in keys}
    calls = [0]
    memo: dict[bytes, tuple[np.ndarray, list[float]]] = {}
    h_rel = [0.01]

    def to_x(u: np.ndarray) -> np.ndarray:
        return np.clip(np.where(log, x0 * np.exp(u * s), x0 + u * s), lo, hi)

    def point(u: np.ndarray) -> dict[str, float]:
        return {**base, **{k: float(v) for k, v in zip(free, to_x(u), strict=True)}}

    def tick(n: int) -> None:
        calls[0] += n
        if progress is not None:
            for _ in range(n):
                progress()

    def fun(u: np.ndarray) -> np.ndarray:
        key = u.tobytes()
        if key not in memo:
            memo[key] = ev.many(effects, [point(u)])[0]
            tick(1)
        return memo[key][0]

    def jac(u: np.ndarray, *_: Any) -> np.ndarray:
        r0 = fun(u)
        steps = []
        for i in range(len(free)):
            h = h_rel[0]
            if u[i] + h > u_hi[i]:  # one-sided away from a limit
                h = -h
            steps.append(h)
        pts = []
        for i, h in enumerate(steps):
            du = np.zeros_like(u)
            du[i] = h
            pts.append(point(u + du))
        # a trace scale's column moves only its own runs' residuals (and its prior): the
        # other runs are not evaluated, their rows of the column are exactly zero, as the
        # difference of two evaluations at the same inputs was (docs/calibration.md, Speed)
        sub = [cols_runs[k] for k in free]
        out = ev.many(effects, pts, sub)
        tick(len(pts))
        j = np.empty((r0.size, len(free)))
        for i, (res_i, h) in enumerate(zip(out, steps, strict=True)):
            full = res_i[0]
            runs = sub[i]
            if runs is not None:
                n_sub = sum(cells[run][1] - cells[run][0] for run in runs)
                if r0.size < n_run_cells or full.size != n_sub + r0.size - n_run_cells:
                    raise RuntimeError("residual rows do not match calibrate_fit._n_cells")
                full = r0.copy()
                at = 0
                for run in runs:
                    a, b = cells[run]
                    full[a:b] = res_i[0][at : at + b - a]
                    at += b - a
                full[n_run_cells:] = res_i[0][at:]
            j[:, i] = (full - r0) / h
        h_rel[0] = 0.003
        return j

    # each run's rows of the residual vector, and the runs each free parameter moves: a
    # trace scale only the runs of its trace (RunModel.trace_key), anything else all
    cells: list[tuple[int, int]] = []
    for m in models:
        a = cells[-1][1] if cells else 0
        cells.append((a, a + _n_cells(m)))
    n_run_cells = cells[-1][1] if cells else 0
    cols_runs: dict[str, tuple[int, ...] | None] = {
        k: (
            tuple(i for i, m in enumerate(models) if m.trace_key == k)
            if k.startswith(TRACE_SCALE)
            else None
        )
        for k in free
    }
    with np.errstate(divide="ignore", invalid="ignore"):  # non-log entries: discarded
        u_lo = np.where(log, np.log(np.where(log, lo, 1.0) / x0) / s, (lo - x0) / s)
        u_hi = np.where(log, np.log(np.where(log, hi, 1.0) / x0) / s, (hi - x0) / s)
    if free:
        # one BLAS thread (one_blas_thread: the SVD of the Jacobian), also when the fit
        # is called outside calibrate / predict
        with one_blas_thread():
            res = least_squares(
                fun,
                np.zeros(len(free)),
                jac=jac,
                bounds=(u_lo, u_hi),
                method="trf",
                x_scale=1.0,
                ftol=FTOL,
                xtol=1e-5,
                gtol=1e-8,
                max_nfev=60,
            )
        u_best = res.x
        jac_best = np.asarray(res.jac)
        valid = bool(res.success)
    else:
        u_best, jac_best, valid = np.zeros(0), np.zeros((0, 0)), True
    fun(u_best)
    r_best, per = memo[u_best.tobytes()]
    values = point(u_best)
    errors = dict.fromkeys(keys, 0.0)
    cov_x = np.zeros((len(free), len(free)))
    if free:
        cov = np.linalg.pinv(jac_best.T @ jac_best)
        x_best = to_x(u_best)
        dx_du = np.where(log, x_best * s, s)  # d x = x s d u in the logarithm, s d u else
        cov_x = cov * np.outer(dx_du, dx_du)
        for i, k in enumerate(free):
            e = s[i] * math.sqrt(max(cov[i, i], 0.0))
            errors[k] = float(x_best[i] * e if log[i] else e)  # d x = x d ln x
    statistic = float(np.sum(r_best**2))
    nuis, eff = split_values(values, effects)
    return Fit(
        effects=tuple((n, dict(v)) for n, v in eff),
        nuisance=nuis,
        values=values,
        errors=errors,
        statistic=statistic,
        per_run={m.run.name: d for m, d in zip(models, per, strict=True)},
        n_free=len(free),
        valid=valid,
        calls=calls[0],
        free=tuple(free),
        limits={k: limits[k] for k in keys},
        covariance=cov_x,
    )


# ----------------------------------------------------------------------------- starts
_AMPLITUDE = {
    "ghost": ("ratio", 0.1),
    "stray_light": ("photons_per_cycle", 0.05),
    "timing_tail": ("fraction", 0.15),
    "afterpulsing": ("prob", 0.02),
}
"""Each candidate's amplitude and the probe value of the start scan."""


def _shape_grid(name: str, structure: Mapping[str, Any]) -> list[dict[str, float]]:
    """The shape parameter's scan of a candidate (seconds), with where the residuals point."""
    if name == "ghost":
        grid = [0.4e-9, 0.7e-9, 1.1e-9, 1.6e-9, 2.3e-9, 3.2e-9, 4.5e-9, 6.3e-9, 8.8e-9, 12e-9]
        # the residual stack's peak at lags a ghost can have (the stack is sized in time)
        t = structure["relative_to_return"].get("ghost_peak_time_s")
        grid += [float(t)] if t is not None else []
        return [{"delay_s": d} for d in grid]
    if name == "stray_light":
        grid = [i * 1.5e-9 for i in range(20)]  # 0-28.5 ns: a third of the 4 ns pulse apart
        t = float(structure["fixed_time"]["peak_time_s"])
        grid += [t] if 0.0 <= t <= 30e-9 else []
        return [{"delay_s": d} for d in grid]
    if name == "timing_tail":
        return [{"tau_s": t} for t in (0.2e-9, 0.4e-9, 0.8e-9, 1.5e-9, 3e-9, 6e-9, 12e-9)]
    if name == "afterpulsing":
        return [{"tau_s": t} for t in (10e-9, 25e-9, 60e-9, 150e-9, 400e-9, 1000e-9)]
    return [{}]


def scan_starts(
    name: str,
    models: Sequence[RunModel],
    base: Fit,
    structure: Mapping[str, Any],
    progress: Callable[[], Any] | None = None,
) -> list[dict[str, Any]]:
    r"""The start of a candidate's fit: the best point of a scan of its shape parameter.

    For each value of the shape parameter (delay or lifetime) on a grid, plus where the
    residual stacks peak, one evaluation at a probe amplitude :math:`a` gives the change
    :math:`\Delta r` of the residuals from the base fit's :math:`r_0`; the amplitude that
    minimises :math:`|r_0 + (\hat a / a)\,\Delta r|^2` to first order is
    :math:`\hat a = -a\, (\Delta r \cdot r_0) / (\Delta r \cdot \Delta r)` (clipped to the
    candidate's limits). The start is the grid point of least linearised statistic at
    its :math:`\hat a`: one evaluation per grid point (in the workers) instead of a fit
    from each of several starts (docs/calibration.md, Speed).

    Returns
    -------
    list of dict
        One start (the effect's values); the catalogue's default for effects without a
        shape scan (``tdc_phase_skew``, ``dead_time_model``).
    """
    from spadscan.calibrate import CANDIDATES

    cand = CANDIDATES[name]
    if name not in _AMPLITUDE:
        return [dict(cand.start)]
    amp, probe = _AMPLITUDE[name]
    grid = _shape_grid(name, structure)
    ev = active_evaluator(models)
    idx = len(base.effects)
    pts, effs = [], []
    for g in grid:
        # strictly inside the limits (1e-3 of the span): a start on a bound (a stray path at
        # delay 0, the TMF8829's crosstalk) stops the trust-region fit where it starts
        shape = {
            k: float(np.clip(v, lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo)))
            for k, v in g.items()
            for lo, hi in [cand.limits[k]]
        }
        start = {**cand.start, **shape, amp: probe}
        effs.append(start)
        vals = dict(base.values)
        vals.update({f"{idx}.{name}.{p}": float(start[p]) for p in cand.params})
        pts.append(vals)
    effects = (*base.effects, (name, dict(cand.start)))
    r0, _ = ev.many(base.effects, [base.values])[0]
    out = ev.many(effects, pts)
    if progress is not None:
        for _ in range(len(pts) + 1):
            progress()
    lo, hi = cand.limits[amp]
    best: tuple[float, dict[str, Any]] | None = None
    for start, (r, _) in zip(effs, out, strict=True):
        dr = r - r0
        dd = float(dr @ dr)
        a_hat = -probe * float(dr @ r0) / dd if dd > 0 else 0.0
        a_hat = float(np.clip(a_hat, lo, hi))
        stat = float(np.sum((r0 + (a_hat / probe) * dr) ** 2))
        if best is None or stat < best[0]:
            # a start strictly inside the limits: the fit differentiates from there; the
            # floor is 1e-3 of the probe (the TMF8829's crosstalk, 1.2e-4 photons a cycle,
            # started at a floor of 0.05 x probe = 20 x its size and the fit did not recover)
            best = (stat, {**start, amp: max(a_hat, 1e-3 * probe)})
    assert best is not None
    return [best[1]]
