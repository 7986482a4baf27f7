"""Detection power of a plan: the Asimov delta statistic of a hidden effect against the baseline.

The noise-free expected histograms of every run with the effect at the given
magnitude (nuisances at identity) replace the file's counts; the baseline (the
three nuisances, no effect) is fitted to them. Its statistic is the Asimov
value of the deviance difference (Cowan, Cranmer, Gross & Vitells, EPJ C 71,
1554 (2011)): the median improvement a fit of the true effect would show on
real data of this plan, before the BIC penalty (k ln n_bins) and the threshold.
Below ``needed`` (threshold + k ln n, k the effect's free parameters; 0 for a
``dead_time_model`` held at the configured dead time) the effect cannot be named
on this plan at that magnitude, however good the candidate's fit.

The runs come from a measurement file, or from a plan: one of
``benchmarks/bench_calibrate.py``'s (``PLAN``, ``bright``, ``klux``, ``sst``) or a plan
TOML, made with ``synth-measurement``'s plan reader and the lab preset (one simulated
cycle a run: only the runs' configs and bins are used, the counts are replaced and
the cycles set to the plan's); ``--architecture`` puts every run in one architecture.

    python benchmarks/calibrate_asimov.py FILE.h5 \\
        '[["timing_tail", {"fraction": 0.05, "tau_s": 0.3e-9}], ...]'
    python benchmarks/calibrate_asimov.py PLAN --architecture sst \\
        '[["dead_time_model", {"model": "paralyzable", "dead_time_s": 10e-9}]]'
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _plan_measurement(source: str, architecture: str | None, sets: list[str]) -> object:
    import bench_calibrate as bc

    from spadscan.measurement import instrument_config_toml
    from spadscan.synth import load_plan, synthesize

    named = {"PLAN": bc.PLAN, "bright": bc.PLAN_BRIGHT, "klux": bc.PLAN_KLUX, "sst": bc.PLAN_SST}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "plan.toml"
        path.write_text(named[source] if source in named else Path(source).read_text())
        full = load_plan(path, None, None if architecture is None else (architecture,))
        plan = load_plan(path, 1, None if architecture is None else (architecture,))
    base_sets = [bc.SETS[i + 1] for i in range(0, len(bc.SETS), 2)]
    m = synthesize(instrument_config_toml("lab", [], [*base_sets, *sets]), plan, seed=1)
    # a run of several architectures is stored once per architecture, named with its suffix
    cycles = {p.name: p.cycles for p in full}
    runs = tuple(
        dataclasses.replace(
            r, n_cycles=cycles.get(r.name) or cycles[r.name.removesuffix("_" + r.architecture)]
        )
        for r in m.runs
    )
    return dataclasses.replace(m, runs=runs)


def main() -> int:
    from spadscan import calibrate as cal
    from spadscan.measurement import read_measurement

    ap = argparse.ArgumentParser()
    ap.add_argument("source", help="FILE.h5, PLAN, bright, klux, sst or a plan TOML")
    ap.add_argument("cases", help='JSON: [["effect", {params}], ...]')
    ap.add_argument("--architecture", default=None, help="every run in this architecture")
    ap.add_argument("--set", action="append", default=[], dest="sets", help="config key=value")
    args = ap.parse_args()
    cases = json.loads(args.cases)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if args.source.endswith(".h5"):
            measurement = read_measurement(args.source)
        else:
            measurement = _plan_measurement(args.source, args.architecture, args.sets)
        models = cal.build_models(measurement, seed=0)
        n_bins = sum(int(m.run.histogram.shape[-1]) for m in models)
        truth = {"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0}
        for name, values in cases:
            for m in models:
                mu = m.expected(truth, [(name, values)])
                m.run = dataclasses.replace(m.run, histogram=mu.copy())
                m.cache.clear()
            f = cal.fit(models)
            held = {**values, "held": ("dead_time_s",)} if name == "dead_time_model" else values
            k = cal._n_effect_params((name, held))
            need = cal.DEFAULT_THRESHOLD + k * math.log(n_bins)
            print(json.dumps({"effect": name, "params": values,
                              "runs": [f"{m.run.name} ({m.run.architecture})" for m in models],
                              "asimov_delta_statistic": round(f.statistic, 2),
                              "per_run": {r: round(v, 2) for r, v in f.per_run.items()},
                              "needed": round(need, 1),
                              "nuisance": f.nuisance}), flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
