"""``calibrate_fit.least_squares_fit`` runs its trust region on one BLAS thread.

Under load, OpenBLAS's default threads (one per core) made the fit's SVD of the
Jacobian 100x dearer in CPU (3330 x 15: 150-170 ms against 1.5 ms at load 10;
docs/calibration.md, Speed, s22).
"""

from __future__ import annotations

import pytest
import scipy.optimize
from threadpoolctl import threadpool_info

from spadscan import calibrate_fit


class _Stop(Exception):
    pass


def test_the_trust_region_sees_one_blas_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[list[int]] = []

    def fake(*_args: object, **_kw: object) -> None:
        seen.append([d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"])
        raise _Stop

    monkeypatch.setattr(scipy.optimize, "least_squares", fake)
    with pytest.raises(_Stop):
        calibrate_fit.least_squares_fit([], [], {"a": 1.0}, {"a": (None, None)}, {"a": 1.0})
    assert len(seen) == 1 and seen[0] and set(seen[0]) == {1}


def _blas_threads(*_args: object) -> list[int]:
    return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]


def test_the_limit_holds_inside_and_is_restored_after() -> None:
    before = _blas_threads()
    with calibrate_fit.one_blas_thread():
        inside = _blas_threads()
    assert inside and set(inside) == {1}
    assert _blas_threads() == before


def test_forked_workers_run_on_one_blas_thread() -> None:
    """The evaluator's workers, forked outside any limit: they set it as they start
    (``calibrate_fit._worker_start``); forked inside one they would inherit it too."""
    ev = calibrate_fit.Evaluator([], workers=2)
    try:
        seen = list(ev._pool.map(_blas_threads, range(4)))
    finally:
        ev.close()
    assert len(seen) == 4 and all(s and set(s) == {1} for s in seen)


def test_calibrate_and_predict_run_on_one_blas_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole calibration (``calibrate.calibrate``: the fits, the goodness of fit's
    Cholesky factors, the detection limits' lstsq) and ``calibrate.predict``."""
    from spadscan import calibrate as cal

    seen: list[list[int]] = []

    def record(*_args: object, **_kw: object) -> dict[str, object]:
        seen.append(_blas_threads())
        return {}

    monkeypatch.setattr(cal, "_calibrate", record)
    monkeypatch.setattr(cal, "_predict", record)
    cal.calibrate([], workers=1)
    cal.predict(None, [])  # type: ignore[arg-type]
    assert len(seen) == 2 and all(s and set(s) == {1} for s in seen)
