"""Figures and ``report.md`` of ``spadscan calibrate`` and the plot of ``spadscan predict``."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from spadscan.calibrate import CalibrationResult, RunModel
    from spadscan.measurement import Measurement

__all__ = ["plot_predict", "plot_runs", "report_markdown"]


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    from spadscan.outputs.jsonfile import atomic_output

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    with atomic_output(path, "wb") as fh:
        fh.write(buf.getvalue())


def plot_runs(models: Sequence[RunModel], result: CalibrationResult, folder: Path) -> None:
    """One PNG per run: measured, baseline and extended model, and normalised residuals of both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spadscan.calibrate import normalised_residuals

    folder.mkdir(exist_ok=True)
    b, e = result.baseline, result.extended
    for m in models:
        t_ns = 1e9 * (m.run.t0_s + (np.arange(m.run.histogram.shape[-1]) + 0.5) * m.run.bin_s)
        mub = m.expected(b.nuisance, b.effects)
        zb = normalised_residuals(m, mub)
        mue = m.expected(e.nuisance, e.effects)
        ze = normalised_residuals(m, mue)
        fig, (a0, a1) = plt.subplots(2, 1, figsize=(8, 5), sharex=True, height_ratios=(2, 1))
        a0.step(t_ns, m.counts, where="mid", color="k", lw=0.8, label="measured")
        a0.plot(t_ns, mub, color="tab:blue", lw=1, label="baseline")
        if e.effects:
            a0.plot(
                t_ns,
                mue,
                color="tab:red",
                lw=1,
                ls="--",
                label="extended: " + ", ".join(result.named),
            )
        a0.set_ylabel("counts")
        a0.set_title(f"{m.run.name} ({m.run.architecture})")
        a0.legend(fontsize=8)
        a1.plot(t_ns, zb, color="tab:blue", lw=0.7, label="baseline")
        if e.effects:
            a1.plot(t_ns, ze, color="tab:red", lw=0.7, label="extended")
        a1.axhline(0, color="k", lw=0.5)
        a1.set_ylabel("(n - mu) / sqrt(V)")
        a1.set_xlabel("time after the pulse centre [ns]")
        fig.tight_layout()
        _save(fig, folder / f"{m.run.name}.png")


def plot_predict(models: Sequence[RunModel], path: str) -> None:
    """Measured vs predicted (nuisances at 1: as the config says), one panel per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spadscan.calibrate import NUISANCES

    n = len(models)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.6 * rows), squeeze=False)
    nuis = {"s_sig": 1.0, "s_bg": 1.0, "t_off": 0.0}
    assert set(nuis) == set(NUISANCES)
    for ax, m in zip(axes.flat, models, strict=False):
        t_ns = 1e9 * (m.run.t0_s + (np.arange(m.run.histogram.shape[-1]) + 0.5) * m.run.bin_s)
        ax.step(t_ns, m.counts, where="mid", color="k", lw=0.7)
        ax.plot(t_ns, m.expected(nuis), color="tab:red", lw=0.9)
        ax.set_title(m.run.name, fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    if path == "-":
        raise ValueError("--plot needs a file")
    _save(fig, Path(path))


TIE_BIC = 2.0
"""Delta BIC below which two candidates are reported as not told apart (Kass & Raftery,
JASA 90, 773 (1995): a BIC difference of 0-2 is "not worth more than a bare mention")."""


def near_ties(result: CalibrationResult) -> list[tuple[str, float, str, float]]:
    """The named cause and every other candidate within :data:`TIE_BIC` of it (step 1).

    Examples
    --------
    >>> from types import SimpleNamespace as NS
    >>> r = NS(named=("ghost",), threshold=10.0, candidates=(NS(effect="ghost", delta_ic=74.84),
    ...        NS(effect="timing_tail", delta_ic=74.65), NS(effect="stray_light", delta_ic=24.5)))
    >>> near_ties(r)  # type: ignore[arg-type]
    [('ghost', 74.84, 'timing_tail', 74.65)]
    """
    if not result.named or not result.candidates:
        return []
    top = result.candidates[0]
    if top.effect != result.named[0]:
        return []
    return [
        (top.effect, top.delta_ic, c.effect, c.delta_ic)
        for c in result.candidates[1:]
        if c.delta_ic > result.threshold and top.delta_ic - c.delta_ic < TIE_BIC
    ]


def _f(x: Any, fmt: str = ".4g") -> str:
    return "n/a" if x is None else format(float(x), fmt)


def report_markdown(
    measurement: Measurement,
    models: Sequence[RunModel],
    result: CalibrationResult,
    doc: dict[str, Any],
    elapsed_s: float,
) -> str:
    """``report.md``: what was wrong, the named cause and its evidence, the gain."""
    base = doc["baseline"]
    rs = base["residual_structure"]
    lines = [
        f"# Calibration of {measurement.path or 'a measurement'}",
        "",
        f"{len(models)} runs ({', '.join(sorted({m.run.architecture for m in models}))}), "
        f"{sum(int(m.run.histogram.shape[-1]) for m in models)} bins, {elapsed_s:.1f} s.",
        "",
        "## Baseline (the config as given, nuisances fitted jointly)",
        "",
        f"- statistic {base['statistic']:.1f} on {base['dof']} dof, p = {base['p_value']:.3g} "
        f"({rs['p_value_method']})",
    ]
    nu = base["nuisance"]
    err = nu["errors"]
    lines.append(
        f"- s_sig = {nu['s_sig']:.4f} +- {err['s_sig']:.4f}, s_bg = {nu['s_bg']:.4f} +- "
        f"{err['s_bg']:.4f}, t_off = {1e12 * nu['t_off']:.1f} +- {1e12 * err['t_off']:.1f} ps"
    )
    lines += [
        "",
        "Where the residuals sit (normalised residuals stacked; chi2 / positions, p):",
        "",
    ]
    for key in ("relative_to_return", "fixed_time", "phase"):
        v = rs[key]
        extra = f", largest at {1e9 * v['peak_time_s']:.2f} ns" if "peak_time_s" in v else ""
        lines.append(f"- {key}: {v['chi2']:.1f} / {v['dof']}, p = {v['p_value']:.3g}{extra}")
    for key in ("signal_scaling", "background_scaling"):
        v = rs[key]
        lines.append(
            f"- {key}: Spearman rho {_f(v['spearman_rho'], '.2f')}, p = {_f(v['p_value'], '.3g')}"
        )
    lines += [
        "",
        f"## Candidates (ranked by delta BIC; named when above {result.threshold:g})",
        "",
        "| effect | params | errors | delta statistic | delta IC | nuisances refitted |",
        "|---|---|---|---|---|---|",
    ]
    for c, cr in zip(doc["candidates"], result.candidates, strict=True):
        p = ", ".join(f"{k}={_fmt(v)}" for k, v in c["params"].items() if k != "offsets_s")
        e = ", ".join(f"{k}={_fmt(v)}" for k, v in c["param_errors"].items() if k != "offsets_s")
        lines.append(
            f"| {c['effect']} | {p} | {e} | {c['delta_statistic']:.1f} | {c['delta_ic']:.1f} | "
            f"{'yes' if cr.joint else 'no (screen: a lower bound)'} |"
        )
    if result.detection:
        lines += [
            "",
            "What this file could have shown (detection limits): each candidate's Asimov delta "
            "statistic at a small magnitude (the median improvement a file with that effect "
            "would show, nuisances refitted to first order) against what naming it needs; "
            "below it, a candidate not named says nothing about that magnitude.",
            "",
            "| effect | at | Asimov delta statistic | needed | named at the median |",
            "|---|---|---|---|---|",
        ]
        for d in result.detection:
            at = ", ".join(f"{k}={_fmt(v)}" for k, v in d["params"].items() if k != "offsets_s")
            at = at or "20 ps rms"
            named = {None: "n/a", True: "yes", False: "**no**"}[d["median_named"]]
            lines.append(
                f"| {d['effect']} | {at} | {_f(d['asimov_delta_statistic'], '.1f')} | "
                f"{d['needed']:.1f} | {named} |"
            )
    calls = ", ".join(f"{c.effect} {c.fit.calls}" for c in result.candidates)
    lines += ["", f"Model evaluations per fit: baseline {result.baseline.calls}; {calls}."]
    named = doc["named_cause"]
    lines += [
        "",
        "## Named cause",
        "",
        ("**" + ", ".join(named) + "**" if named else "None: the data agree with the model."),
        "",
        *[
            f"Not told apart: `{a}` (delta BIC {da:.2f}) and `{b}` ({db:.2f}) differ by less "
            f"than {TIE_BIC:g} (Kass & Raftery 1995: not worth more than a bare mention); "
            "this file names the first only by rank.\n"
            for a, da, b, db in near_ties(result)
        ],
        f"Extended model: `{doc['extended']['config_path']}`, a `--config` file naming its "
        "base preset (`spadscan scan --config calibrated.toml`); the signal scale is in "
        "`laser.avg_power_w`, the background scale and the time offset in "
        "`instrument.background_scale` and `instrument.time_offset_s`.",
        "",
        "## Gain on held-out runs",
        "",
    ]
    g = doc["gain"]
    lines.append(
        f"- held-out statistic: baseline {_f(g['held_out_baseline'], '.1f')}, extended "
        f"{_f(g['held_out_extended'], '.1f')}, relative gain {_f(g['relative_gain'], '.3f')}"
    )
    rb = g["range_bias_m"]
    if rb["measured"]:
        cm = {k: 100 * float(np.mean(v)) for k, v in rb.items()}
        lines.append(
            f"- CMM range bias, mean over held-out runs: measured {cm['measured']:+.2f} cm, "
            f"baseline predicts {cm['baseline']:+.2f} cm, extended {cm['extended']:+.2f} cm"
        )
    lines.append("")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    if isinstance(v, list):
        return "[...]"
    return f"{float(v):.4g}"
