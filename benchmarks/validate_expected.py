"""Expected histograms against the Monte-Carlo over the grid of issue 11; prints a table.

Lab timing (12 MHz, 80 ns window of 250 ps bins), a 4 x 4 macro-pixel lit
unevenly (weights 0.5 .. 1.5), a 4 ns FWHM return at 20 ns. Grid: background
per SPAD dark / room (1e5 cps) / 10 klux (1.8e6) / 100 klux (1.8e7) detected;
0.05, 5 and 50 signal photons per cycle on the macro-pixel; the three dead-time
models with every effect off; then the passive model with Table II effects
(afterpulsing, crosstalk, jitter), with a jitter tail, and with phase skew.
Per case and architecture: the corrected chi2/dof against the Monte-Carlo's
batch scatter (SST: on the differenced histogram), the centroid difference in
sigma (window 10-45 ns) and the relative difference of the totals
(``expected.validation``).

    PYTHONPATH=. python benchmarks/validate_expected.py [--batches 20] [--cycles 3000]
        [--only LABEL] [--names multi_event,...]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

import numpy as np

NAMES = ["first_photon", "coincidence", "multi_event", "sst"]

BASE_SPAD: dict[str, Any] = dict(
    pdp=0.05, fill_factor=0.605, pitch_m=15e-6, dead_time_s=10e-9, pulse_width_s=0.0,
    dcr_cps=65.0, afterpulse_prob=0.0, afterpulse_tau_s=20e-9, crosstalk_h=0.0,
    crosstalk_v=0.0, crosstalk_d=0.0, jitter_fwhm_s=0.0,
)  # fmt: skip
"""The SPAD of every case, every effect off (a case's own keys go over it)."""
TABLE_II_CROSSTALK: dict[str, Any] = dict(crosstalk_h=0.03021, crosstalk_v=0.01087,
                                          crosstalk_d=0.00725)  # fmt: skip
TABLE_II: dict[str, Any] = dict(afterpulse_prob=0.002, jitter_fwhm_s=150e-12, **TABLE_II_CROSSTALK)
"""The paper's Table II effects: afterpulsing, crosstalk, jitter."""


def setup() -> tuple[Any, Any]:
    """The 4 x 4 macro-pixel and the lab TDC (80 ns of 250 ps bins) of every case."""
    from raycast.sensor import SensorLayout
    from tdc.params import TdcParams

    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6, macro_size=4)
    return layout, TdcParams(bin_s=250e-12, window_s=80e-9, sst_bits=4)


def grid(tdc: Any) -> list[tuple[str, dict[str, Any], float, float, Any]]:
    """The cases (label, SPAD keys, background per SPAD [cps], photons, TDC); a case's
    seed is ``--seed`` plus its place here."""
    cases: list[tuple[str, dict[str, Any], float, float, Any]] = []
    for model in ("nonparalyzable", "paralyzable", "passive"):
        for bg_label, bg in (("dark", 0.0), ("room", 1e5), ("10klux", 1.8e6), ("100klux", 1.8e7)):
            for mu in (0.05, 5.0, 50.0):
                cases.append((f"{model} {bg_label} mu={mu:g}", {"dead_time_model": model}, bg,
                              mu, tdc))  # fmt: skip
    skew = tuple(float(v) for v in 40e-12 * np.sin(np.arange(16)))
    for bg_label, bg, mu in (("dark", 0.0, 50.0), ("10klux", 1.8e6, 5.0), ("100klux", 1.8e7, 0.5)):
        cases.append((f"passive+TableII {bg_label} mu={mu:g}",
                      {"dead_time_model": "passive", **TABLE_II}, bg, mu, tdc))  # fmt: skip
    cases.append(
        (
            "passive+jitter tail 10klux mu=5",
            {
                "dead_time_model": "passive",
                "jitter_fwhm_s": 150e-12,
                "jitter_tail_fraction": 0.2,
                "jitter_tail_tau_s": 200e-12,
            },
            1.8e6,
            5.0,
            tdc,
        )
    )
    cases.append(("passive+skew 10klux mu=5", {"dead_time_model": "passive"}, 1.8e6, 5.0,
                  dataclasses.replace(tdc, sst_skew_s=skew)))  # fmt: skip
    # a fixed output pulse (pulse_width_s <= dead time) after each rising edge
    for model in ("paralyzable", "passive"):
        for bg_label, bg, mu in (("dark", 0.0, 50.0), ("10klux", 1.8e6, 5.0),
                                 ("100klux", 1.8e7, 5.0)):  # fmt: skip
            extra = {"dead_time_model": model, "pulse_width_s": 4e-9}
            cases.append((f"{model}+pulse 4ns {bg_label} mu={mu:g}", extra, bg, mu, tdc))
    cases.append(("passive+pulse 10ns+TableII 10klux mu=5",
                  {"dead_time_model": "passive", "pulse_width_s": 10e-9, **TABLE_II}, 1.8e6, 5.0,
                  tdc))  # fmt: skip
    return cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=20)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--only", default="", help="run the cases whose label contains this")
    ap.add_argument("--names", default=",".join(NAMES), help="architectures, comma-separated")
    args = ap.parse_args()
    names = [n for n in args.names.split(",") if n]
    unknown = sorted(set(names) - set(NAMES))
    if unknown:
        raise SystemExit(f"validate_expected: --names {unknown[0]!r} is unknown; valid: {NAMES}")
    from detector.params import SpadParams
    from expected.histograms import expected_histograms
    from expected.validation import compare, gaussian_flux, monte_carlo_batches

    layout, tdc = setup()
    base = BASE_SPAD
    cases = grid(tdc)
    labels = [c[0] for c in cases]  # the seed of a case is its place in the whole grid
    cases = [c for c in cases if args.only in c[0]]
    print(f"{args.batches} batches x {args.cycles} cycles per case; chi2/dof (null mean 1), "
          "centroid (sigma), total (model/MC - 1)")  # fmt: skip
    head = "case".ljust(34) + "".join(f"{n:>28s}" for n in names)
    print(head)
    t0 = time.perf_counter()
    for label, extra, bg, mu, tdc_case in cases:
        k = labels.index(label)
        spad = SpadParams(**{**base, **extra})
        flux = gaussian_flux(layout, spad, period_s=1 / 12e6, signal_photons=mu, delay_s=20e-9,
                             background_cps=bg, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
        mc = monte_carlo_batches(flux, spad, tdc_case, names, n_cycles=args.cycles,
                                 n_batches=args.batches, seed=args.seed + k)  # fmt: skip
        ex = expected_histograms(flux, spad, tdc_case, names)
        row = label.ljust(34)
        for name in names:
            c = compare(mc[name], ex[name], args.cycles, tdc.bin_s, window=(10e-9, 45e-9),
                        difference=name == "sst")  # fmt: skip
            row += f"{c.chi2_dof:9.2f} {c.centroid_sigma:+6.1f}s {100 * c.total_rel:+6.2f}%  "
        print(row, flush=True)
    print(f"# {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
