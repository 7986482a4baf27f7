"""Detection power of a plan: the Asimov delta statistic of a hidden effect against the baseline.

The noise-free expected histograms of every run with the effect at the given
magnitude (nuisances at identity) replace the file's counts; the baseline (the
three nuisances, no effect) is fitted to them. Its statistic is the Asimov
value of the deviance difference (Cowan, Cranmer, Gross & Vitells, EPJ C 71,
1554 (2011)): the median improvement a fit of the true effect would show on
real data of this plan, before the BIC penalty (k ln n_bins) and the threshold.
Below ``threshold + k ln n`` the effect cannot be named on this plan at that
magnitude, however good the candidate's fit.

    python benchmarks/calibrate_asimov.py FILE.h5 \\
        '[["timing_tail", {"fraction": 0.05, "tau_s": 0.3e-9}], ...]'
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import warnings


def main() -> int:
    from spadscan import calibrate as cal
    from spadscan.measurement import read_measurement

    path, cases = sys.argv[1], json.loads(sys.argv[2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = cal.build_models(read_measurement(path), seed=0)
        n_bins = sum(int(m.run.histogram.shape[-1]) for m in models)
        truth = {"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0}
        for name, values in cases:
            for m in models:
                mu = m.expected(truth, [(name, values)])
                m.run = dataclasses.replace(m.run, histogram=mu.copy())
                m.cache.clear()
            f = cal.fit(models)
            k = len(cal.CANDIDATES[name].params)
            need = cal.DEFAULT_THRESHOLD + k * math.log(n_bins)
            print(json.dumps({"effect": name, "params": values,
                              "asimov_delta_statistic": round(f.statistic, 2),
                              "needed": round(need, 1),
                              "nuisance": f.nuisance}), flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
