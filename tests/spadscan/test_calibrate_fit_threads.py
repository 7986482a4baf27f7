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
