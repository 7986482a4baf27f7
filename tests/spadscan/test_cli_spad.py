"""End-to-end tests of ``spadscan spad``: what it must show (issue 3) and every bad input.

Tolerances are k = 4 standard deviations from Poisson / binomial statistics of
the simulated counts (a Poisson bound is conservative for the dead-time
counters, whose counts are sub-Poisson).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess

import numpy as np
import pytest

from detector import afterpulse_probability, nonparalyzable_rate, paralyzable_rate
from spadscan.cli import main

K_SIGMA = 4.0
IDEAL = ["--set", "spad.pdp=1.0", "--set", "spad.fill_factor=1.0", "--set", "spad.dcr_cps=0.0",
         "--set", "spad.afterpulse_prob=0.0", "--set", "spad.crosstalk_h=0.0",
         "--set", "spad.crosstalk_v=0.0", "--set", "spad.crosstalk_d=0.0"]  # fmt: skip


def run_json(capsys, *argv: str) -> dict:
    code = main(["spad", *argv, "--json", "-"])
    out = capsys.readouterr()
    assert code == 0, out.err
    return json.loads(out.out)


def test_spad_json_has_the_issue_keys(capsys):
    r = run_json(capsys, "--cycles", "200", "--flux-cps", "1e7")
    for key in (
        "config",
        "rows",
        "cols",
        "cycles",
        "period_s",
        "flux_cps",
        "illuminate",
        "count_rate_cps",
        "per_spad_counts",
        "counts_by_cause",
        "analytic",
        "inter_avalanche_histogram",
        "events_per_s",
        "elapsed_s",
        "events_per_cpu_s",
        "cpu_s",
    ):
        assert key in r
    assert r["rows"] == 4 and r["cols"] == 4 and r["illuminate"] == "all"
    assert np.asarray(r["per_spad_counts"]).shape == (4, 4)
    assert r["counts_by_cause"]["signal"] == 0
    assert r["config"]["spad"]["dead_time_model"] == "passive"  # the automotive preset
    assert r["period_s"] == pytest.approx(1 / 750e3)
    assert set(r["inter_avalanche_histogram"]) >= {"bin_s", "counts"}
    assert r["analytic"]["count_rate_cps"] is not None


@pytest.mark.parametrize("model", ["nonparalyzable", "paralyzable"])
def test_spad_count_rate_within_one_percent_of_knoll(capsys, model):
    cycles, n_rate, tau = 2000, 5e7, 10e-9
    r = run_json(
        capsys,
        *IDEAL,
        "--set",
        f"spad.dead_time_model={model}",
        "--set",
        "spad.dead_time_s=10e-9",
        "--flux-cps",
        str(n_rate),
        "--cycles",
        str(cycles),
    )
    expect = (nonparalyzable_rate if model == "nonparalyzable" else paralyzable_rate)(n_rate, tau)
    exposure = 16 * cycles * r["period_s"]
    sigma = math.sqrt(expect * exposure) / exposure
    assert K_SIGMA * sigma < 0.01 * expect
    assert abs(r["count_rate_cps"] / expect - 1) < 0.01
    assert abs(r["count_rate_cps"] - expect) < K_SIGMA * sigma
    assert r["analytic"]["count_rate_cps"] == pytest.approx(float(expect))


def test_spad_low_flux_rate_is_flux_pdp_ff_plus_dcr(capsys):
    cycles, flux = 100_000, 2e5
    r = run_json(
        capsys,
        "--flux-cps",
        str(flux),
        "--cycles",
        str(cycles),
        "--set",
        "spad.crosstalk_h=0.0",
        "--set",
        "spad.crosstalk_v=0.0",
        "--set",
        "spad.crosstalk_d=0.0",
        "--set",
        "spad.afterpulse_prob=0.0",
    )
    expect = flux * 0.05 * 0.605 + 65.0
    exposure = 16 * cycles * r["period_s"]
    assert abs(r["count_rate_cps"] - expect) < K_SIGMA * math.sqrt(expect * exposure) / exposure


def test_spad_dark_afterpulse_share_matches_cascade(capsys):
    cycles = 150_000
    r = run_json(
        capsys,
        "--flux-cps",
        "0",
        "--cycles",
        str(cycles),
        "--set",
        "spad.dcr_cps=1e5",
        "--set",
        "spad.afterpulse_prob=0.05",
        "--set",
        "spad.afterpulse_tau_s=50e-9",
        "--set",
        "spad.dead_time_s=10e-9",
        "--set",
        "spad.dead_time_model=nonparalyzable",
        "--set",
        "spad.crosstalk_h=0.0",
        "--set",
        "spad.crosstalk_v=0.0",
        "--set",
        "spad.crosstalk_d=0.0",
        "--hist-bin-s",
        "2e-9",
        "--hist-bins",
        "200",
    )
    n = sum(r["counts_by_cause"].values())
    p1 = afterpulse_probability(10e-9, 0.05, 50e-9, avalanche_rate_cps=r["count_rate_cps"])
    share = r["counts_by_cause"]["afterpulse"] / n
    assert abs(share - p1) < K_SIGMA * math.sqrt(p1 * (1 - p1) / n)
    assert r["analytic"]["afterpulse_share"] == pytest.approx(
        afterpulse_probability(10e-9, 0.05, 50e-9)
    )
    # the excess of short intervals: first 40 ns vs the 40 ns after 300 ns
    h = np.asarray(r["inter_avalanche_histogram"]["counts"])
    assert h[5:25].sum() > h[150:170].sum() + K_SIGMA * math.sqrt(2 * h[150:170].sum())


def test_spad_one_lit_crosstalk_ratios(capsys):
    cycles = 20_000
    r = run_json(
        capsys,
        "--illuminate",
        "1,2",
        "--flux-cps",
        "2e7",
        "--cycles",
        str(cycles),
        "--set",
        "spad.pdp=1.0",
        "--set",
        "spad.fill_factor=1.0",
        "--set",
        "spad.dcr_cps=0.0",
        "--set",
        "spad.afterpulse_prob=0.0",
        "--set",
        "spad.crosstalk_h=0.03",
        "--set",
        "spad.crosstalk_v=0.01",
        "--set",
        "spad.crosstalk_d=0.007",
        "--set",
        "spad.dead_time_model=nonparalyzable",
    )
    assert r["illuminate"] == [1, 2]
    counts = np.asarray(r["per_spad_counts"])
    n_src = counts[1, 2]
    m = r["measured"]["crosstalk_ratios"]
    expect = r["analytic"]["crosstalk_ratios"]
    n_class = {"h": 2, "v": 2, "d": 4}
    for cls in ("h", "v", "d"):
        p = expect[cls]
        assert abs(m[cls] - p) < K_SIGMA * math.sqrt(p * (1 - p) / (n_class[cls] * n_src)), cls
    assert r["analytic"]["crosstalk_ratios_first_order"] == pytest.approx(
        {"h": 0.03, "v": 0.01, "d": 0.007}
    )


def test_spad_passive_curve_below_nonparalyzable_and_turns_over(capsys):
    rates = {}
    for flux in (3e6, 1e8, 3e9):
        cycles = max(30, int(3e5 / (flux * 16 * 1.333e-6)))
        r = run_json(capsys, *IDEAL, "--flux-cps", str(flux), "--cycles", str(cycles))
        exposure = 16 * cycles * r["period_s"]
        sigma = math.sqrt(max(r["count_rate_cps"], 1.0) * exposure) / exposure
        assert r["count_rate_cps"] <= nonparalyzable_rate(flux, 10e-9) + K_SIGMA * sigma
        assert abs(r["count_rate_cps"] - r["analytic"]["count_rate_cps"]) < K_SIGMA * sigma
        rates[flux] = (r["count_rate_cps"], sigma)
    (peak, s1), (high, s2) = rates[1e8], rates[3e9]
    assert high < peak - K_SIGMA * math.hypot(s1, s2)


def test_spad_plot_and_json_file(tmp_path, capsys):
    png, js = tmp_path / "bench.png", tmp_path / "out" / "bench.json"
    code = main(["spad", "--cycles", "100", "--plot", str(png), "--json", str(js)])
    assert code == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(js.read_text())["cycles"] == 100
    assert "count rate" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--set", "spad.pdp=1.2"], "spad.pdp"),
        (["--set", "spad.fill_factor=-0.1"], "spad.fill_factor"),
        (["--set", "spad.fill_factor=1.01"], "spad.fill_factor"),
        (["--set", "spad.dcr_cps=-5"], "spad.dcr_cps"),
        (["--set", "spad.dead_time_s=-1e-9"], "spad.dead_time_s"),
        (["--set", "spad.afterpulse_tau_s=-2e-8"], "spad.afterpulse_tau_s"),
        (["--set", "spad.jitter_fwhm_s=-1e-12"], "spad.jitter_fwhm_s"),
        (
            [
                "--set",
                "spad.crosstalk_h=0.3",
                "--set",
                "spad.crosstalk_v=0.2",
                "--set",
                "spad.crosstalk_d=0.1",
            ],
            "spad.crosstalk_h",
        ),
        (["--set", "spad.dcr_cps=[65.0, 70.0, 80.0]"], "spad.dcr_cps"),
        (["--set", "spad.dead_time_model=ideal"], "spad.dead_time_model"),
        (["--set", "spad.nonsense=1"], "spad.nonsense"),
        (["--flux-cps=-1e6"], "--flux-cps"),
        (["--flux-cps", "nan"], "--flux-cps"),
        (["--illuminate", "4,0"], "--illuminate"),
        (["--illuminate=0,-1"], "--illuminate"),
        (["--rows", "three"], "--rows"),
        (["--illuminate", "middle"], "--illuminate"),
        (["--rows", "0"], "--rows"),
        (["--cycles", "0"], "--cycles"),
        (["--hist-bin-s", "0"], "--hist-bin-s"),
        (["--plot", "out.jpg"], "--plot"),
    ],
)
def test_spad_bad_input_one_line_exit_2(capsys, argv, needle):
    try:
        code = main(["spad", "--cycles", "10", *argv])
    except SystemExit as exc:  # argparse usage errors exit from the parser
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err
    assert "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith("spadscan") and "error:" in err


def test_spad_console_script_subprocess(tmp_path):
    exe = shutil.which("spadscan")
    assert exe is not None, "the spadscan console script is not installed"
    good = subprocess.run(
        [exe, "spad", "--cycles", "50", "--json", "-"], capture_output=True, text=True, timeout=120
    )
    assert good.returncode == 0, good.stderr
    assert json.loads(good.stdout)["cycles"] == 50
    bad = subprocess.run(
        [exe, "spad", "--illuminate", "9,9"], capture_output=True, text=True, timeout=120
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "--illuminate" in bad.stderr
    assert "Traceback" not in bad.stderr
