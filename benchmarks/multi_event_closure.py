"""The ``multi_event`` expected histogram's closure against the Monte-Carlo; prints a table.

Issue 12's regimes (s22's "closure bias"), 60 x 3000 cycles each with the seeds of
``validate_expected.py`` (a case's place in its grid): per case the corrected
chi2/dof against the batch scatter, the centroid difference (10-45 ns, in sigma of
its batch scatter) and the total, model / Monte-Carlo - 1, with the Monte-Carlo's
standard error of the total. Then the diagnosis of what is left: the same passive
SPADs at 10 and 100 klux, 5 photons, with Table II crosstalk only and with none
(seeds of their own), and the chain step's share of the total: each case's model at
250 ps against 31.25 ps steps.

``--variants``: per case, the totals of four converters on the same events: an OR
width of 0.1 ps and no converter dead time (the SPAD edges the OR sees: crosstalk
cascades), the OR width alone, the dead time alone, both (the case's), each model /
Monte-Carlo - 1 and, for the last three, the same relative to the first (their share
of the edges; paired errors). ``--generations K``: the ``multi_event`` model's crosstalk
cascade generations (``expected.architectures.MULTI_EVENT_CROSSTALK_GENERATIONS``; 1 is
s23's first order).

    PYTHONPATH=. python benchmarks/multi_event_closure.py [--batches 60] [--cycles 3000]
        [--only LABEL] [--no-steps] [--variants] [--generations K]
"""

from __future__ import annotations

import argparse
import dataclasses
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
    ap.add_argument(
        "--variants",
        action="store_true",
        help="the OR width and the converter dead time apart (same events)",
    )
    ap.add_argument(
        "--generations",
        type=int,
        default=0,
        help="the model's crosstalk cascade generations (default: the model's)",
    )
    args = ap.parse_args()
    import expected.architectures as arch
    from detector.params import SpadParams
    from expected.histograms import expected_histograms
    from expected.validation import compare, gaussian_flux, monte_carlo_batches

    if args.generations > 0:
        arch.MULTI_EVENT_CROSSTALK_GENERATIONS = args.generations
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
        if args.variants:
            variants(label, flux, spad, tdc, args.batches, args.cycles, args.seed + k)
            continue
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


def variants(
    label: str, flux: Any, spad: Any, tdc: Any, n_batches: int, n_cycles: int, seed: int
) -> None:
    """Print the totals of the four converters of ``--variants`` on the same events."""
    import detector
    from expected.architectures import BinGrid, expected_multi_event
    from expected.macro_pixel import solve_macro_pixel
    from tdc.multi_event import MultiEventParams, multi_event

    p = MultiEventParams.from_tdc(tdc)
    conv = {
        "OR 0.1 ps, dead 0": dataclasses.replace(p, or_width_s=1e-13, dead_time_s=0.0),
        f"OR {p.or_width_s * 1e9:g} ns, dead 0": dataclasses.replace(p, dead_time_s=0.0),
        f"OR 0.1 ps, dead {p.dead_time_s * 1e9:g} ns": dataclasses.replace(p, or_width_s=1e-13),
        "the case's": p,
    }
    mc: dict[str, list[float]] = {k: [] for k in conv}
    for child in np.random.SeedSequence(seed).spawn(n_batches):
        ev = detector.simulate(flux, spad, n_cycles=n_cycles, rng=np.random.default_rng(child),
                               threads=1)  # fmt: skip
        for name, q in conv.items():
            mc[name].append(float(multi_event(ev, q).counts[0].sum()))
    sol = solve_macro_pixel(flux, spad, max_step_s=tdc.bin_s)
    grid = BinGrid.from_tdc(tdc)
    model = {k: n_cycles * float(expected_multi_event(sol, q, grid).sum()) for k, q in conv.items()}
    first = next(iter(conv))
    x0 = np.asarray(mc[first])
    print(label)
    for name in conv:
        x = np.asarray(mc[name])
        err = x.std(ddof=1) / np.sqrt(x.size) / x.mean()
        rel = model[name] / x.mean() - 1.0
        row = f"    {name:24s} {100 * rel:+7.3f} +- {100 * err:.3f} % ({rel / err:+5.1f} sigma)"
        if name != first:
            q = x / x0
            eq = q.std(ddof=1) / np.sqrt(q.size) / q.mean()
            rq = model[name] / model[first] / q.mean() - 1.0
            row += f"   share {100 * rq:+7.3f} +- {100 * eq:.3f} % ({rq / eq:+5.1f} sigma)"
        print(row, flush=True)


if __name__ == "__main__":
    main()
