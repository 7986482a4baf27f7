"""Characterise a SPAD array on the bench: count rate, afterpulsing, crosstalk, dead time.

A uniform, constant incident photon rate (before fill factor and PDP) falls on
every SPAD of a small array, or on one of them; the laser is off. The SPAD
Monte-Carlo (``detector``) runs for the given number of free-running cycles
and the command reports what a SPAD designer measures in the lab: the count
rate beside the dead-time model's prediction, the avalanches by cause, the
crosstalk ratio of each neighbour class when one SPAD is lit, and the
inter-avalanche time histogram (the standard afterpulsing measurement).
"""

from __future__ import annotations

import argparse
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from spadbase.errors import ConfigError
from spadscan.commands._common import (
    atomic_output,
    check_file_outputs,
    config_from_args,
    write_json,
)

if TYPE_CHECKING:
    from detector import Events, SpadParams

WARM_UP_RUNS = 6  # untimed runs before the timed one (run: the block pool's depth + 2)
HELP = "characterise a SPAD array: count rate, afterpulsing, crosstalk (laser off)"
DEFAULT_PRESET = "automotive"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rows", type=int, default=4, metavar="N", help="SPAD rows [4]")
    p.add_argument("--cols", type=int, default=4, metavar="N", help="SPAD columns [4]")
    p.add_argument(
        "--flux-cps",
        type=float,
        default=1e6,
        metavar="F",
        help="incident photons/s per lit SPAD, before fill factor and PDP [1e6]",
    )
    p.add_argument(
        "--illuminate",
        default="all",
        metavar="all|ROW,COL",
        help="light on all SPADs or on one [all]",
    )
    p.add_argument(
        "--cycles",
        type=int,
        default=1000,
        metavar="N",
        help="laser cycles (period 1 / laser.rep_rate_hz) [1000]",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed [0]")
    p.add_argument(
        "--hist-bin-s",
        type=float,
        default=1e-9,
        metavar="B",
        help="inter-avalanche histogram bin [s] [1e-9]",
    )
    p.add_argument(
        "--hist-bins",
        type=int,
        default=400,
        metavar="N",
        help="inter-avalanche histogram bins [400]",
    )
    p.add_argument("--json", metavar="PATH|-", help="write the result as JSON ('-' = stdout)")
    p.add_argument(
        "--plot",
        metavar="PATH.png",
        help="plot the inter-avalanche histogram and the count-rate curves",
    )


def _illuminated(text: str, rows: int, cols: int) -> tuple[str | list[int], np.ndarray]:
    """Parse ``--illuminate``: ("all" | [r, c], (n_spad,) bool mask)."""
    mask = np.zeros(rows * cols, dtype=bool)
    if text.strip().lower() == "all":
        mask[:] = True
        return "all", mask
    parts = text.split(",")
    try:
        r, c = (int(v) for v in parts)
    except ValueError:
        raise ConfigError(f"--illuminate {text!r}: expected 'all' or ROW,COL") from None
    if not (0 <= r < rows and 0 <= c < cols):
        raise ConfigError(
            f"--illuminate {text!r} is outside the {rows} x {cols} array "
            f"(ROW in 0..{rows - 1}, COL in 0..{cols - 1})"
        )
    mask[r * cols + c] = True
    return [r, c], mask


def _check_args(args: argparse.Namespace) -> None:
    for flag, value, low in (
        ("--rows", args.rows, 1),
        ("--cols", args.cols, 1),
        ("--cycles", args.cycles, 1),
        ("--hist-bins", args.hist_bins, 1),
    ):
        if value < low:
            raise ConfigError(f"{flag} {value} must be >= {low}")
    if args.rows * args.cols > 100_000:
        raise ConfigError(f"--rows x --cols = {args.rows * args.cols} SPADs is more than 100000")
    if not (math.isfinite(args.flux_cps) and args.flux_cps >= 0.0):
        raise ConfigError(f"--flux-cps {args.flux_cps!r} must be a finite rate >= 0")
    if not (math.isfinite(args.hist_bin_s) and args.hist_bin_s > 0.0):
        raise ConfigError(f"--hist-bin-s {args.hist_bin_s!r} must be > 0")
    if args.plot and not args.plot.lower().endswith(".png"):
        raise ConfigError(f"--plot {args.plot!r}: expected a .png path")
    check_file_outputs(args)  # before any work: a bad path must not cost a simulation


class _Bench:
    """Accumulates what the bench measures, chunk by chunk (memory stays flat)."""

    def __init__(self, n_spad: int, period_s: float, bin_s: float, n_bins: int) -> None:
        self.period_s = period_s
        self.counts = np.zeros(n_spad, np.int64)
        self.by_cause = np.zeros(5, np.int64)
        self.last_t = np.full(n_spad, np.nan)
        self.bin_s = bin_s
        self.hist = np.zeros(n_bins, np.int64)
        self.n_intervals = 0
        self.elapsed_s = 0.0  # time spent here, not in the Monte-Carlo
        self.cpu_s = 0.0  # this thread's CPU time here (the helper thread may work meanwhile)

    def __call__(self, events: Events) -> None:
        t0, c0 = time.perf_counter(), time.thread_time()
        self._add(events)
        self.elapsed_s += time.perf_counter() - t0
        self.cpu_s += time.thread_time() - c0

    def _add(self, events: Events) -> None:
        d = events.data
        spad = d["spad"].astype(np.int64)
        t = d["cycle"] * self.period_s + d["t_s"]
        self.counts += np.bincount(spad, minlength=self.counts.shape[0])
        self.by_cause += np.bincount(d["cause"], minlength=5)
        # the same stable order; on 16-bit keys numpy's stable sort is a radix sort
        key = spad.astype(np.uint16) if self.counts.shape[0] <= 1 << 16 else spad
        order = np.argsort(key, kind="stable")
        s, ts = spad[order], t[order]
        first = np.ones(s.shape[0], dtype=bool)
        first[1:] = s[1:] != s[:-1]
        prev = np.empty_like(ts)
        prev[1:] = ts[:-1]
        prev[first] = self.last_t[s[first]]
        dt = ts - prev
        dt = dt[np.isfinite(dt)]
        self.n_intervals += dt.shape[0]
        idx = np.floor(dt / self.bin_s).astype(np.int64)
        idx = idx[(idx >= 0) & (idx < self.hist.shape[0])]
        self.hist += np.bincount(idx, minlength=self.hist.shape[0])
        last = np.flatnonzero(np.append(s[1:] != s[:-1], True))
        self.last_t[s[last]] = ts[last]


def _analytic(spad: SpadParams, trigger_cps: np.ndarray, source: int | None, layout: Any) -> dict:
    """Closed-form expectations for the bench run (see ``docs/detector.md``)."""
    from detector import (
        afterpulse_cascade,
        afterpulse_probability,
        afterpulse_share,
        crosstalk_ratios,
        get_dead_time_model,
        neighbour_table,
    )

    model = get_dead_time_model(spad.dead_time_model)
    p1 = afterpulse_probability(
        spad.dead_time_s, spad.afterpulse_prob, spad.trap_tau_s, spad.trap_weights
    )
    rate = first = None
    if model.count_rate is not None:
        per_spad = np.asarray(model.count_rate(trigger_cps, spad), dtype=np.float64)
        rate = float(per_spad.mean())
        # first order: each avalanche adds p1/(1-p1) afterpulses and fires each
        # neighbour j with its class probability (detector.crosstalk)
        own = per_spad * (1.0 + afterpulse_cascade(p1))
        nb, p = neighbour_table(layout, spad)
        inflow = np.where(nb >= 0, own[np.maximum(nb, 0)] * p, 0.0).sum(axis=1)
        first = float((own + inflow).mean())
    out: dict[str, Any] = {
        "model": model.name,
        "reference": model.reference,
        "count_rate_cps": rate,
        "count_rate_first_order_cps": first,
        "trigger_rate_cps": float(trigger_cps.mean()),
        "low_flux_count_rate_cps": float(trigger_cps.mean()),
        "detection_efficiency": spad.detection_efficiency,
        "afterpulse_probability": p1,
        "afterpulse_share": afterpulse_share(p1),
        "note": "count_rate_cps: the dead-time formula for the primary triggers; "
        "count_rate_first_order_cps adds afterpulsing (cascade) and first-order crosstalk",
    }
    if source is not None:
        out["crosstalk_ratios_first_order"] = crosstalk_ratios(
            layout, spad, source, max_generations=1
        )
        out["crosstalk_ratios"] = crosstalk_ratios(layout, spad, source)
    return out


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    config = config_from_args(args)
    illuminate, mask = _illuminated(args.illuminate, args.rows, args.cols)

    from detector import constant_flux, neighbour_classes, simulate_into
    from raycast.sensor import SensorLayout

    spad = config.spad
    macro = math.gcd(args.rows, args.cols, config.receiver.macro_size)
    layout = SensorLayout(
        n_rows=args.rows, n_cols=args.cols, pitch_m=spad.pitch_m, macro_size=macro
    )
    dcr = spad.dcr_per_spad(layout.n_spad)  # a wrong-shaped spad.dcr_cps fails here
    period_s = 1.0 / config.laser.rep_rate_hz
    flux = constant_flux(layout, args.flux_cps, period_s, illuminated=mask)
    bench = _Bench(layout.n_spad, period_s, args.hist_bin_s, args.hist_bins)
    rng = np.random.default_rng(np.random.SeedSequence(args.seed))
    from spadscan.jit_cache import SPAD_KERNELS, CompileWatch, cold_kernels, note_compiling

    # (with --json - stdout is the document: no note, but the JSON still says so)
    said = note_compiling(SPAD_KERNELS) if args.json != "-" else bool(cold_kernels(SPAD_KERNELS))
    # what numba compiles meanwhile, counted (and said, if the look ahead missed it)
    watch = CompileWatch(say=args.json != "-", said=said).start()
    # one-off costs first, outside the timed run, as bench_detector.py warms up: numba
    # compiles the kernels (first run) or loads them from its cache (0.2-0.5 s, more
    # than the Monte-Carlo of a small array), the helper thread starts, the block
    # buffers are made and paged in (a first run of 16 SPADs x 1000 cycles took
    # 4.6-5.2 ms of CPU, a second 2.3 ms). Then WARM_UP_RUNS runs of up to ~1e6
    # expected carriers each (so a run of up to that many warms up at its own length: the
    # block schedule, hence the pooled arrays, follow the run's length; warm-ups of 17
    # cycles before a timed run of 100 on the automotive column left it 35 % slower per
    # CPU-s than bench_detector.py, s22), from generators of their own, so the run below draws
    # exactly what it would without them: a used block array comes back from the
    # pool only behind _POOL_DEPTH = 4 others of its size (detector._streams), so
    # the first ~5 runs of a block schedule still allocate and page in new arrays
    # (the timed run after 3 warm-ups took 2.0-2.8 ms of CPU, after 6 1.7-2.0, as
    # the later ones: load 10, issue 15). The steady state is what
    # bench_detector.py's median measures.
    per_cycle = float(np.sum(flux.background_rate_cps * spad.detection_efficiency + dcr))
    warm_cycles = max(1, min(args.cycles, int(1e6 / max(per_cycle * period_s, 1e-300))))
    t_load = time.perf_counter()
    try:
        for k in range(WARM_UP_RUNS):
            simulate_into(
                flux, spad, lambda _ev: None, n_cycles=warm_cycles, rng=np.random.default_rng(k)
            )
        load_s = time.perf_counter() - t_load
        n_warm = watch.compiled
        t0, c0 = time.perf_counter(), time.process_time()
        stats = simulate_into(flux, spad, bench, n_cycles=args.cycles, rng=rng)
    finally:
        watch.stop()
    compiled = n_warm > 0
    compiled_in_run = watch.compiled > n_warm  # none: the warm-up compiled them all
    # the Monte-Carlo's own time: the bench's counting above is not the simulator's;
    # CPU time of both threads (the helper makes variate blocks), which a shared
    # machine's load does not inflate as it does the wall time
    elapsed = time.perf_counter() - t0 - bench.elapsed_s
    cpu = time.process_time() - c0 - bench.cpu_s

    exposure_s = args.cycles * period_s
    trigger = flux.background_rate_cps * spad.detection_efficiency + dcr
    source = None if illuminate == "all" else int(np.flatnonzero(mask)[0])
    causes = ("signal", "background", "dark", "afterpulse", "crosstalk")
    by_cause = {c: int(n) for c, n in zip(causes, bench.by_cause, strict=True)}
    total = int(bench.counts.sum())
    measured: dict[str, Any] = {
        "afterpulse_share": by_cause["afterpulse"] / total if total else None,
        "crosstalk_share": by_cause["crosstalk"] / total if total else None,
    }
    if source is not None:
        n_src = int(bench.counts[source])
        measured["illuminated_counts"] = n_src
        measured["crosstalk_ratios"] = {
            cls: (float(bench.counts[idx].mean()) / n_src if idx and n_src else None)
            for cls, idx in neighbour_classes(layout, source).items()
        }
    out = {
        "config": config.to_dict(),
        "rows": args.rows,
        "cols": args.cols,
        "cycles": args.cycles,
        "period_s": period_s,
        "exposure_s": exposure_s,
        "flux_cps": args.flux_cps,
        "illuminate": illuminate,
        "seed": args.seed,
        "count_rate_cps": total / (layout.n_spad * exposure_s),
        "per_spad_counts": bench.counts.reshape(args.rows, args.cols),
        "counts_by_cause": by_cause,
        "analytic": _analytic(spad, trigger, source, layout),
        "measured": measured,
        "inter_avalanche_histogram": {
            "bin_s": args.hist_bin_s,
            "counts": bench.hist,
            "n_intervals": bench.n_intervals,
        },
        "stats": {
            "arrivals": stats.n_arrivals,
            "lost": stats.n_lost,
            "extended": stats.n_extended,
            "crosstalk_truncated": stats.n_truncated,
        },
        "events": total,
        "events_per_s": total / elapsed if elapsed > 0 else None,
        "elapsed_s": elapsed,
        "events_per_cpu_s": total / cpu if cpu > 0 else None,
        "cpu_s": cpu,
        # compiled (or loaded) before the clock started, as numba's compile events say
        "elapsed_includes_compile": compiled_in_run,
        "analysis_elapsed_s": bench.elapsed_s,
        # one-off, not in elapsed_s: compiling the kernels (first run) or loading them,
        # and the warm-up runs
        "timing": {
            "kernel_setup_s": load_s,
            "kernels_compiled": compiled,
            "warm_up_cycles": warm_cycles,
            "warm_up_runs": WARM_UP_RUNS,
        },
    }
    if args.json != "-":
        _print_summary(out, spad)
    if args.json:
        write_json(out, args.json)
    if args.plot:
        _plot(out, spad, args.plot)
    return 0


def _print_summary(out: dict, spad: SpadParams) -> None:
    a = out["analytic"]
    lit = "all SPADs" if out["illuminate"] == "all" else f"SPAD {tuple(out['illuminate'])}"
    print(
        f"SPAD bench: {out['rows']} x {out['cols']} SPADs, {spad.dead_time_model} dead time "
        f"{spad.dead_time_s * 1e9:g} ns, {out['cycles']} cycles of "
        f"{out['period_s'] * 1e6:.4g} us (laser off)"
    )
    print(
        f"light: {out['flux_cps']:.4g} photons/s on {lit}; PDP x FF = "
        f"{a['detection_efficiency']:.4g}"
    )
    ana = a["count_rate_cps"]
    print(
        f"count rate: {out['count_rate_cps']:.5g} /s per SPAD"
        + (
            f" (analytic {ana:.5g} /s for the primaries, {a['model']}; "
            f"{a['count_rate_first_order_cps']:.5g} /s with afterpulsing and crosstalk)"
            if ana is not None
            else ""
        )
    )
    c = out["counts_by_cause"]
    print(f"avalanches: {out['events']} (" + ", ".join(f"{k} {v}" for k, v in c.items()) + ")")
    m = out["measured"]
    if m["afterpulse_share"] is not None:
        print(
            f"afterpulse share: {100 * m['afterpulse_share']:.3g} % (analytic "
            f"{100 * a['afterpulse_share']:.3g} %, non-paralyzable cascade)"
        )
    if "crosstalk_ratios" in m:
        ratio = ", ".join(
            f"{k} {v:.4g} (analytic {a['crosstalk_ratios'][k]:.4g})"
            for k, v in m["crosstalk_ratios"].items()
            if v is not None
        )
        print(f"crosstalk per illuminated avalanche: {ratio}")
    rates = []
    if out["events_per_s"]:
        rates.append(f"{out['events_per_s']:.3g} /s wall")
    if out["events_per_cpu_s"]:
        rates.append(f"{out['events_per_cpu_s']:.3g} per CPU-s of both threads")
    setup = out["timing"]
    print(
        f"simulated {out['events']} avalanches in {out['elapsed_s']:.3g} s"
        + (f" ({', '.join(rates)})" if rates else "")
        + f"; before it {setup['kernel_setup_s']:.3g} s "
        + (
            "compiling the kernels (first run only) and warm-up runs"
            if setup["kernels_compiled"]
            else "loading the compiled kernels and warm-up runs"
        )
    )


def _plot(out: dict, spad: SpadParams, path: str) -> None:
    import dataclasses

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from detector import (
        DEAD_TIME_MODELS,
        constant_flux,
        get_dead_time_model,
        inter_avalanche_survival,
        simulate,
    )
    from raycast.sensor import SensorLayout

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    hist = out["inter_avalanche_histogram"]
    counts = np.asarray(hist["counts"], dtype=float)
    edges = hist["bin_s"] * np.arange(counts.shape[0] + 1)
    ax1.stairs(counts, edges * 1e9, label="simulated")
    rate = out["analytic"]["trigger_rate_cps"]
    n_int = hist["n_intervals"]
    if rate > 0 and n_int and spad.dead_time_model == "nonparalyzable":
        for p_ap, style, label in (
            (spad.afterpulse_prob, "r-", "analytic, with afterpulsing"),
            (0.0, "k--", "analytic, Poisson only"),
        ):
            sv = inter_avalanche_survival(
                edges, rate, spad.dead_time_s, p_ap, spad.trap_tau_s, spad.trap_weights
            )
            ax1.plot(
                0.5 * (edges[1:] + edges[:-1]) * 1e9, n_int * -np.diff(sv), style, lw=1, label=label
            )
    ax1.set_yscale("log")
    ax1.set(
        xlabel="time to the next avalanche of the same SPAD [ns]",
        ylabel="intervals / bin",
        title=f"inter-avalanche histogram ({spad.dead_time_model})",
    )
    ax1.legend(fontsize=8)

    dead = spad.dead_time_s if spad.dead_time_s > 0 else 1e-9
    flux = np.geomspace(1e-3, 1e2, 200) / dead
    bare = dataclasses.replace(
        spad,
        pdp=1.0,
        fill_factor=1.0,
        dcr_cps=0.0,
        afterpulse_prob=0.0,
        crosstalk_h=0.0,
        crosstalk_v=0.0,
        crosstalk_d=0.0,
    )
    one = SensorLayout(n_rows=1, n_cols=1, pitch_m=spad.pitch_m, macro_size=1)
    rng = np.random.default_rng(np.random.SeedSequence(out["seed"]))
    for name, color in zip(DEAD_TIME_MODELS, ("C0", "C1", "C2"), strict=True):
        sp = dataclasses.replace(bare, dead_time_model=name)
        model = get_dead_time_model(name)
        if model.count_rate is not None:
            ax2.loglog(flux, model.count_rate(flux, sp), color=color, label=f"{name} (analytic)")
        pts = np.geomspace(1e-2, 30.0, 7) / dead
        sim = []
        for f in pts:
            n_cyc = int(min(2e5, max(50, 4000 / (min(f, 1 / dead) * out["period_s"]))))
            ev = simulate(constant_flux(one, f, out["period_s"]), sp, n_cycles=n_cyc, rng=rng)
            sim.append(len(ev) / (n_cyc * out["period_s"]))
        ax2.loglog(pts, sim, "o", color=color, ms=4, mfc="none")
    ax2.loglog(flux, flux, "k:", lw=0.8, label="no dead time")
    eta = out["analytic"]["detection_efficiency"]
    if out["flux_cps"] > 0:
        ax2.plot([out["flux_cps"] * eta], [out["count_rate_cps"]], "k*", ms=9, label="this run")
    ax2.set_ylim(flux.min() / 3.0, 3.0 / dead)
    ax2.set(
        xlabel="trigger rate n (photons x PDP x FF + DCR) [1/s]",
        ylabel="count rate [1/s]",
        title=f"count rate, dead time {spad.dead_time_s * 1e9:g} ns (o: Monte-Carlo)",
    )
    ax2.legend(fontsize=8)
    with atomic_output(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
