"""The ``multi_event`` expected histogram's closure against the Monte-Carlo; prints a table.

Issue 12's regimes (s22's "closure bias"), 60 x 3000 cycles each with the seeds of
``validate_expected.py`` (a case's place in its grid): per case the corrected
chi2/dof against the batch scatter, the centroid difference (10-45 ns, in sigma of
its batch scatter) and the total, model / Monte-Carlo - 1, with the Monte-Carlo's
standard error of the total. Then the diagnosis of what is left: the same passive
SPADs at 10 and 100 klux, 5 photons, with Table II crosstalk only and with none
(seeds of their own), and the chain step's share of the total: each case's model at
250 ps against 31.25 ps steps.

    PYTHONPATH=. python benchmarks/multi_event_closure.py [--batches 60] [--cycles 3000]
        [--only LABEL] [--no-steps]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from validate_expected import BASE_SPAD, TABLE_II, TABLE_II_CROSSTALK, grid, setup


def grid_index(label: str) -> int:
    """The place of a case in ``validate_expected.py``'s grid (its seed's offset)."""
    return [c[0] for c in grid(setup()[1])].index(label)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=60)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--only", default="", help="run the cases whose label contains this")
    ap.add_argument("--no-steps", action="store_true", help="skip the 31.25 ps step models")
    args = ap.parse_args()
    from detector.params import SpadParams
    from expected.histograms import expected_histograms
    from expected.validation import compare, gaussian_flux, monte_carlo_batches

    layout, tdc = setup()
    base, xt, table_ii = BASE_SPAD, TABLE_II_CROSSTALK, TABLE_II
    pas = {"dead_time_model": "passive"}
    cases: list[tuple[str, dict[str, Any], float, float, int | None]] = [
        # label, spad, background per SPAD [cps], photons, seed offset
        ("passive+TableII 10klux mu=5", {**pas, **table_ii}, 1.8e6, 5.0, None),
        ("passive 10klux mu=5", pas, 1.8e6, 5.0, None),
        ("nonparalyzable dark mu=50", {"dead_time_model": "nonparalyzable"}, 0.0, 50.0, None),
        ("passive+TableII dark mu=50", {**pas, **table_ii}, 0.0, 50.0, None),
        ("nonparalyzable 100klux mu=50", {"dead_time_model": "nonparalyzable"}, 1.8e7, 50.0,
         None),
        ("passive+crosstalk 10klux mu=5", {**pas, **xt}, 1.8e6, 5.0, 900),
        ("passive+crosstalk 100klux mu=5", {**pas, **xt}, 1.8e7, 5.0, 902),
        ("passive 100klux mu=5", pas, 1.8e7, 5.0, None),
    ]  # fmt: skip
    steps = "" if args.no_steps else "; step: the 250 ps model / the 31.25 ps one - 1"
    print(f"multi_event, {args.batches} batches x {args.cycles} cycles per case: chi2/dof "
          "(null mean 1), centroid (sigma), total (model/MC - 1) +- the MC's error"
          + steps)  # fmt: skip
    t0 = time.perf_counter()
    for label, extra, bg, mu, own in cases:
        if args.only not in label:
            continue
        k = own if own is not None else grid_index(label)
        spad = SpadParams(**{**base, **extra})
        flux = gaussian_flux(layout, spad, period_s=1 / 12e6, signal_photons=mu, delay_s=20e-9,
                             background_cps=bg, weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
        batches = monte_carlo_batches(flux, spad, tdc, ["multi_event"], n_cycles=args.cycles,
                                      n_batches=args.batches, seed=args.seed + k)  # fmt: skip
        mc = batches["multi_event"]
        ex = expected_histograms(flux, spad, tdc, ["multi_event"])["multi_event"]
        c = compare(mc, ex, args.cycles, tdc.bin_s, window=(10e-9, 45e-9))
        tot = mc.sum(axis=1)
        err = tot.std(ddof=1) / np.sqrt(tot.size) / tot.mean()
        row = (f"{label:32s} {c.chi2_dof:5.2f} {c.centroid_sigma:+5.1f}s "
               f"{100 * c.total_rel:+6.3f} +- {100 * err:.3f} % "
               f"({c.total_rel / err:+4.1f} sigma)")  # fmt: skip
        if not args.no_steps:
            fine = expected_histograms(flux, spad, tdc, ["multi_event"], max_step_s=31.25e-12)
            row += f"   step {100 * (ex.sum() / fine['multi_event'].sum() - 1):+.4f} %"
        print(row, flush=True)
    print(f"# {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
