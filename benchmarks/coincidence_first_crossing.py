"""Where the ``coincidence`` model's first rising edge misses the Monte-Carlo; prints a table.

Passive SPADs without crosstalk or jitter on the 4 x 4 macro-pixel of
``validate_expected.py`` (12 MHz, 80 ns window of 250 ps bins, weights 0.5-1.5, a
4 ns return at 20 ns), k = 2, 4 ns coincidence window, one conversion a cycle. Per
stretch of bins: the Monte-Carlo's counts per cycle, model / Monte-Carlo - 1 and in
sigma of the batch scatter, the stretch's mean squared pull (uncorrected, every bin
with counts); then the first crossing's hazard per ns (counts in the ns over the
survival at its start), Monte-Carlo and model (docs/expected.md, "coincidence without
crosstalk: where the misfit sits").

    PYTHONPATH=. python benchmarks/coincidence_first_crossing.py [--background 1.8e7]
        [--photons 5] [--batches 60] [--cycles 3000] [--seed 99]
"""

from __future__ import annotations

import argparse

import numpy as np

STRETCHES_NS = (0, 0.25, 0.5, 1, 2, 5, 10, 15, 18, 20, 25, 35, 50, 65, 80)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--background", type=float, default=1.8e7, help="detected per SPAD [1/s]")
    ap.add_argument("--photons", type=float, default=5.0)
    ap.add_argument("--batches", type=int, default=60)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=99)
    args = ap.parse_args()
    from validate_expected import BASE_SPAD, setup

    import detector
    from detector.params import SpadParams
    from expected.architectures import BinGrid, expected_coincidence
    from expected.macro_pixel import solve_macro_pixel
    from expected.validation import gaussian_flux
    from tdc.coincidence import CoincidenceParams, coincidence

    layout, tdc = setup()
    spad = SpadParams(**{**BASE_SPAD, "dead_time_model": "passive"})
    flux = gaussian_flux(layout, spad, period_s=1 / 12e6, signal_photons=args.photons,
                         delay_s=20e-9, background_cps=args.background,
                         weights=np.linspace(0.5, 1.5, 16))  # fmt: skip
    p = CoincidenceParams.from_tdc(tdc)
    sol = solve_macro_pixel(flux, spad, max_step_s=tdc.bin_s)
    ex = expected_coincidence(sol, p, BinGrid.from_tdc(tdc))
    h = []
    for child in np.random.SeedSequence(args.seed).spawn(args.batches):
        ev = detector.simulate(flux, spad, n_cycles=args.cycles,
                               rng=np.random.default_rng(child), threads=1)  # fmt: skip
        h.append(coincidence(ev, p).counts[0].astype(np.float64) / args.cycles)
    mc = np.stack(h)
    m = mc.mean(0)
    se = mc.std(0, ddof=1) / np.sqrt(args.batches)
    tot = mc.sum(1)
    print(f"{args.batches} x {args.cycles} cycles, background {args.background:g} /s per SPAD, "
          f"{args.photons:g} photons; total model/MC - 1 {ex.sum() / m.sum() - 1:+.4%} "
          f"+- {tot.std(ddof=1) / np.sqrt(args.batches) / m.sum():.4%}")  # fmt: skip
    used = se > 0
    z = np.zeros_like(m)
    z[used] = (ex - m)[used] / se[used]
    print(f"mean squared pull over the {int(used.sum())} bins with counts: "
          f"{np.mean(z[used] ** 2):.2f}")  # fmt: skip
    print("stretch [ns]     MC per cycle   model/MC - 1   sigma   mean sq. pull")
    edges = [int(round(t / (tdc.bin_s * 1e9))) for t in STRETCHES_NS]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        x = mc[:, a:b].sum(1)
        mm, ee, e = x.mean(), x.std(ddof=1) / np.sqrt(args.batches), ex[a:b].sum()
        sq = np.mean(z[a:b][used[a:b]] ** 2) if used[a:b].any() else 0.0
        print(f"{a * tdc.bin_s * 1e9:5.2f}-{b * tdc.bin_s * 1e9:5.2f}   {mm:10.5f}   "
              f"{e / mm - 1:+10.3%}   {(e - mm) / ee:+6.1f}   {sq:6.2f}")  # fmt: skip
    s_mc = 1.0 - np.concatenate([[0.0], np.cumsum(m)])
    s_ex = 1.0 - np.concatenate([[0.0], np.cumsum(ex)])
    per_ns = int(round(1e-9 / tdc.bin_s))
    print("ns    hazard MC [1/ns]   model   model/MC - 1   survival MC, model")
    for a in range(0, 20 * per_ns, per_ns):
        if s_mc[a] < 1e-3:
            break
        hm, he = m[a : a + per_ns].sum() / s_mc[a], ex[a : a + per_ns].sum() / s_ex[a]
        print(f"{a // per_ns:3d}   {hm:.4f}   {he:.4f}   {he / hm - 1:+.2%}   "
              f"{s_mc[a]:.4f}, {s_ex[a]:.4f}")  # fmt: skip


if __name__ == "__main__":
    main()
