"""``spadscan sweep`` on a LocalCluster: bad specs, determinism, a killed worker, resuming.

The sweeps are small (4 points, 300 rays, 20 cycles, 3 repeats at 2 distances) and share
one 2-worker ``LocalCluster`` (``--scheduler`` path); the CLI run builds its own 1-worker
cluster. The test that kills a worker runs last: the cluster's nanny restarts it.
"""

from __future__ import annotations

import json
import os
import signal
import textwrap
from pathlib import Path

import numpy as np
import pytest

from spadbase.errors import ConfigError
from spadscan.build import trace_key
from spadscan.cli import main
from spadscan.sweep import SweepInterrupted, max_range_rows, read_results_csv, run_sweep
from spadscan.sweep_spec import design_coordinates, load_spec, parse_spec
from spadscan.sweep_workloads import point_seed_sequence, seed_int

SPEC = """\
base = "automotive"
seed = 3
overrides = ["numerics.rays=300"]
[axes]
"laser.avg_power_w" = [0.03, 0.3]
"ambient.irradiance_w_m2" = [0.0, 1.96]
[workload]
kind = "range_curve"
distances_m = [5.0, 12.0]
reflectivities = [0.5]
cycles = 20
repeats = 3
"""
N_POINTS, N_ROWS = 4, 4 * 4 * 2  # points; points x architectures x distances


def _spec(tmp_path: Path, text: str = SPEC, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cl:
        yield cl


@pytest.fixture(scope="module")
def reference(cluster, tmp_path_factory):
    """The uninterrupted sweep on the 2-worker cluster: its results.csv text and result."""
    tmp = tmp_path_factory.mktemp("reference")
    result = run_sweep(_spec(tmp), tmp / "out", scheduler=cluster.scheduler_address, progress=False)
    return (tmp / "out" / "results.csv").read_text(), result


# ----------------------------------------------------------------------------- bad input
BAD = {
    "top key": ('base = "automotive"\nbases = 1\n[workload]\nkind = "frame"\n', "bases"),
    "base": ('base = "automotiv"\n[workload]\nkind = "frame"\n', "base"),
    "axis key": (SPEC.replace('"laser.avg_power_w"', '"laser.avg_powr_w"'), "laser.avg_powr_w"),
    "axis section": (SPEC.replace('"laser.avg_power_w"', '"lazer.avg_power_w"'), "lazer"),
    "value at one point": (SPEC.replace("[0.03, 0.3]", "[0.03, -1.0]"), "laser.avg_power_w"),
    "axis form": (SPEC.replace("[0.03, 0.3]", "{linspace = [0.03, 0.3]}"), "linspace"),
    "range on a grid": (SPEC.replace("[0.03, 0.3]", "{uniform = [0.03, 0.3]}"), "design.kind"),
    "integer key": (
        SPEC.replace('"laser.avg_power_w" = [0.03, 0.3]', '"tdc.sst_bits" = [4.5]'),
        "tdc.sst_bits",
    ),
    "repeated value": (SPEC.replace("[0.03, 0.3]", "[0.03, 0.03]"), "laser.avg_power_w"),
    "workload kind": (SPEC.replace('kind = "range_curve"', 'kind = "frames"'), "workload.kind"),
    "workload key": (SPEC.replace("cycles = 20", "cycle = 20"), "workload.cycle"),
    "distance beyond the window": (SPEC.replace("[5.0, 12.0]", "[5.0, 250.0]"), "distances_m"),
    "design samples": (SPEC + '[design]\nkind = "random"\n', "design.samples"),
    "overrides": (SPEC.replace('"numerics.rays=300"', '"numerics.rayz=300"'), "numerics.rayz"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_spec_stops_before_any_work(tmp_path, capsys, case) -> None:
    text, key = BAD[case]
    out = tmp_path / "out"
    rc = main(["sweep", str(_spec(tmp_path, text)), "--out", str(out), "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("spadscan: error: ")
    assert key in err
    assert not out.exists()  # before any work: not even the folder


@pytest.mark.parametrize(
    ("argv", "key"),
    [
        (["--preset", "lab"], "--preset"),
        (["--workers", "0"], "--workers"),
        (["--set", "spad.pdp=2"], "spad.pdp"),
        (["--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], "--workers"),
    ],
)
def test_bad_options_stop_before_any_work(tmp_path, capsys, argv, key) -> None:
    out = tmp_path / "out"
    rc = main(["sweep", str(_spec(tmp_path)), "--out", str(out), "-q", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and key in err
    assert not out.exists()


def test_a_missing_spec_file_is_named(tmp_path, capsys) -> None:
    rc = main(["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "nope.toml" in err and err.count("\n") == 1


# ----------------------------------------------------------------------------- the design
def test_designs_linspace_logspace_and_latin_hypercube(tmp_path) -> None:
    spec = load_spec(
        _spec(
            tmp_path,
            """\
            base = "automotive"
            [axes]
            "laser.avg_power_w" = {logspace = [0.01, 1.0, 3]}
            "tdc.sst_bits" = {linspace = [2, 6, 3]}
            [workload]
            kind = "frame"
            """,
        )
    )
    coords = design_coordinates(spec)
    assert len(coords) == 9
    np.testing.assert_allclose(sorted({c["laser.avg_power_w"] for c in coords}), [0.01, 0.1, 1.0])
    assert sorted({c["tdc.sst_bits"] for c in coords}) == [2, 4, 6]
    assert all(type(c["tdc.sst_bits"]) is int for c in coords)

    doc = {
        "base": "automotive",
        "axes": {
            "laser.avg_power_w": {"loguniform": [0.01, 1.0]},
            "spad.pdp": {"uniform": [0.1, 0.5]},
        },
        "design": {"kind": "latin_hypercube", "samples": 10, "seed": 7},
        "workload": {"kind": "frame"},
    }
    lhs = design_coordinates(parse_spec(doc))
    assert lhs == design_coordinates(parse_spec(doc))  # the design's own seed
    # one sample in each of the 10 strata of every axis
    u_power = np.log(np.array([c["laser.avg_power_w"] for c in lhs]) / 0.01) / np.log(100.0)
    u_pdp = (np.array([c["spad.pdp"] for c in lhs]) - 0.1) / 0.4
    for u in (u_power, u_pdp):
        assert sorted(np.floor(u * 10).astype(int)) == list(range(10))
    other = design_coordinates(parse_spec({**doc, "design": {**doc["design"], "seed": 8}}))
    assert other != lhs


def test_point_seeds_depend_on_the_seed_and_coordinates_only() -> None:
    a = point_seed_sequence(3, {"x.a": 1.0, "x.b": "passive"})
    b = point_seed_sequence(3, {"x.b": "passive", "x.a": 1.0})  # key order is not order of work
    assert a.spawn_key == b.spawn_key and seed_int(a) == seed_int(b)
    assert seed_int(point_seed_sequence(4, {"x.a": 1.0, "x.b": "passive"})) != seed_int(a)
    assert seed_int(point_seed_sequence(3, {"x.a": 2.0, "x.b": "passive"})) != seed_int(a)


def test_max_range_at_90_percent() -> None:
    spec = load_spec_from_text(SPEC)

    def row(d: float, f: float, pid: str = "p") -> dict:
        return {
            "point_id": pid,
            "architecture": "sst",
            "reflectivity": 0.5,
            "distance_m": d,
            "detection_fraction": f,
            "laser.avg_power_w": 0.03,
            "ambient.irradiance_w_m2": 0.0,
        }

    rows = [
        row(5, 1.0),
        row(10, 0.9),  # the level itself passes
        row(20, 0.5),
        row(40, 0.95),  # a far pass after a failure: the farthest pass, not continuous
        row(5, 0.5, "q"),  # pile-up at the nearest distance
        row(10, 1.0, "q"),
        row(20, 0.95, "q"),
        row(5, 0.2, "r"),
        row(10, 0.89, "r"),
    ]
    _cols, out = max_range_rows(spec, rows)
    got = {
        r["point_id"]: (r["max_range_m"], r["min_range_m"], r["continuous"], r["limit"])
        for r in out
    }
    assert got == {
        "p": (40, 5, False, "beyond_farthest"),
        "q": (20, 10, True, "beyond_farthest"),
        "r": (None, None, False, "none"),
    }
    rows[3] = row(40, 0.3)
    got_p = max_range_rows(spec, rows)[1][0]
    assert (got_p["max_range_m"], got_p["continuous"], got_p["limit"]) == (10, True, "within")


def load_spec_from_text(text: str):  # noqa: D103
    import tomllib

    return parse_spec(tomllib.loads(text))


# ----------------------------------------------------------------------------- the trace
def test_trace_free_keys_leave_the_traced_response_unchanged() -> None:
    """What the response reuse (and the trace seed) leave out is never read by the trace."""
    from spadscan.config import load_config, resolve_config
    from spadscan.histogram import run_histogram

    base = ["numerics.rays=300", "target.distance_m=8.0"]

    def traced(*sets: str):
        config = resolve_config(load_config("automotive", None, [*base, *sets]))
        return config, run_histogram(config, n_cycles=1, seed=11).response

    c0, r0 = traced()
    changes = [
        "laser.avg_power_w=0.3",
        "laser.pulse_fwhm_s=2e-9",
        "ambient.irradiance_w_m2=19.6",
        "spad.pdp=0.3",
        "spad.dead_time_s=2e-8",
        "tdc.sst_bits=6",
        "numerics.time_step_s=1e-10",
        "scan.cycles_per_position=7",
    ]
    for change in changes:
        c1, r1 = traced(change)
        assert trace_key(c1) == trace_key(c0), change
        for name in ("signal_spad", "signal_delay_s", "signal_fraction", "background_coupling_m2"):
            np.testing.assert_array_equal(getattr(r1, name), getattr(r0, name), err_msg=change)
    c2, r2 = traced("receiver.lens_diameter_m=0.006")  # the aperture is geometry
    assert trace_key(c2) != trace_key(c0)
    assert not np.array_equal(r2.signal_fraction, r0.signal_fraction)


# ----------------------------------------------------------------------------- the engine
def test_the_reference_sweep(reference) -> None:
    text, result = reference
    rows = read_results_csv(result.out_dir / "results.csv")
    assert len(rows) == N_ROWS
    assert list(rows[0])[:5] == [
        "laser.avg_power_w",
        "ambient.irradiance_w_m2",
        "architecture",
        "distance_m",
        "reflectivity",
    ]
    assert {"detection_fraction", "bias_m", "precision_m"} <= set(rows[0])
    doc = json.loads((result.out_dir / "sweep.json").read_text())
    assert doc["n_points"] == N_POINTS and doc["engine"]["kind"] == "scheduler"
    assert len(list((result.out_dir / "points").glob("*.json"))) == N_POINTS
    assert (result.out_dir / "max_range.csv").is_file()
    assert (result.out_dir / "figures" / "max_range_vs_laser.avg_power_w.png").is_file()
    for r in rows:
        assert 0.0 <= float(r["detection_fraction"]) <= 1.0
        assert float(r["valid_fraction"]) >= float(r["detection_fraction"])
    # the headline: one row per point, architecture and reflectivity
    assert len(read_results_csv(result.out_dir / "max_range.csv")) == N_POINTS * 4


def test_the_table_does_not_depend_on_the_worker_count(tmp_path, capsys, reference) -> None:
    """The CLI on its own 1-worker LocalCluster gives the 2-worker table, byte for byte."""
    out = tmp_path / "out"
    rc = main(
        ["sweep", str(_spec(tmp_path)), "--out", str(out), "--workers", "1", "-q", "--no-figures"]
    )
    assert rc == 0, capsys.readouterr().err
    assert (out / "results.csv").read_text() == reference[0]
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["engine"]["kind"] == "LocalCluster" and doc["engine"]["workers"] == 1
    # the workers ran this worktree's code
    for info in doc["engine"]["worker_info"].values():
        assert Path(info["spadscan_file"]).resolve().parents[1] == Path(__file__).parents[2]


def test_workers_running_other_code_are_refused(tmp_path, cluster, monkeypatch) -> None:
    import spadscan.sweep as sweep

    monkeypatch.setattr(sweep, "code_fingerprint", lambda: "not the workers' sources")
    with pytest.raises(sweep.SweepError, match="runs other spadscan code"):
        run_sweep(
            _spec(tmp_path), tmp_path / "out", scheduler=cluster.scheduler_address, progress=False
        )
    assert not list((tmp_path / "out" / "points").glob("*.json"))


def test_a_resumed_sweep_equals_an_uninterrupted_one(tmp_path, cluster, reference) -> None:
    spec, out = _spec(tmp_path), tmp_path / "out"
    with pytest.raises(SweepInterrupted):
        run_sweep(
            spec,
            out,
            scheduler=cluster.scheduler_address,
            progress=False,
            figures=False,
            stop_after=2,
        )
    assert len(list((out / "points").glob("*.json"))) == 2
    assert not (out / "sweep.json").exists() and not (out / "results.csv").exists()
    with pytest.raises(ConfigError, match="--resume"):  # no silent reuse of stored points
        run_sweep(spec, out, scheduler=cluster.scheduler_address, progress=False)
    result = run_sweep(
        spec, out, scheduler=cluster.scheduler_address, progress=False, figures=False, resume=True
    )
    assert (result.resumed, result.computed) == (2, 2)
    assert (out / "results.csv").read_text() == reference[0]
    assert not list((out / "points").glob(".*.part"))  # nothing half-written left
    # a stored point of other sources is named on resume (the fingerprint holds no sources)
    first = sorted((out / "points").glob("*.json"))[0]
    record = json.loads(first.read_text())
    first.write_text(json.dumps({**record, "code": "other"}))
    with pytest.warns(UserWarning, match="1 of the 4 stored points"):
        again = run_sweep(spec, out, progress=False, figures=False, resume=True)
    assert again.computed == 0 and (out / "results.csv").read_text() == reference[0]


def test_seeding_does_not_depend_on_the_order_or_the_design(tmp_path, cluster, reference) -> None:
    """Two of the reference's points, listed in reverse order in a smaller design."""
    text = SPEC.replace("[0.03, 0.3]", "[0.3, 0.03]").replace("[0.0, 1.96]", "[1.96]")
    result = run_sweep(
        _spec(tmp_path, text),
        tmp_path / "out",
        scheduler=cluster.scheduler_address,
        progress=False,
        figures=False,
    )
    rows = read_results_csv(result.out_dir / "results.csv")
    ref = read_results_csv(reference[1].out_dir / "results.csv")
    assert len(rows) == N_ROWS // 2
    assert rows[0]["laser.avg_power_w"] == "0.3"  # design order kept
    assert sorted(map(str, rows)) == sorted(
        str(r) for r in ref if r["ambient.irradiance_w_m2"] == "1.96"
    )


def test_a_frame_sweep_reports_run_scan_metrics(tmp_path, cluster) -> None:
    """Each point's rows are ``run_scan``'s metrics with the point's seed."""
    from spadscan.config import load_config, resolve_config
    from spadscan.pipeline import run_scan

    sets = ["scan.fov_x_deg=1.0", "numerics.rays=300", "scan.cycles_per_position=10"]
    text = f"""\
    base = "automotive"
    seed = 5
    overrides = {json.dumps(sets)}
    [axes]
    "laser.avg_power_w" = [0.03, 0.3]
    [workload]
    kind = "frame"
    scene = "street"
    """
    result = run_sweep(
        _spec(tmp_path, text),
        tmp_path / "out",
        scheduler=cluster.scheduler_address,
        progress=False,
        figures=False,
    )
    rows = result.rows
    assert result.columns[:5] == (
        "laser.avg_power_w",
        "architecture",
        "within_15cm_fraction",
        "valid_fraction",
        "rmse_m",
    )
    assert len(rows) == 2 * 4
    power = 0.3
    config = resolve_config(load_config("automotive", None, [*sets, f"laser.avg_power_w={power}"]))
    seed = seed_int(point_seed_sequence(5, {"laser.avg_power_w": power}))
    direct = run_scan(config, "street", seed=seed, workers=1, progress=False).metrics
    for row in rows:
        if row["laser.avg_power_w"] == power:
            m = direct["architectures"][row["architecture"]]
            assert row["within_15cm_fraction"] == m["within_15cm_fraction"]
            assert row["valid_fraction"] == m["valid_fraction"]
            assert row["rmse_m"] == m["rmse_m"]


def test_a_killed_worker_loses_nothing_and_counts_nothing_twice(
    tmp_path, cluster, reference
) -> None:
    """After the first stored point, a worker busy with another point is SIGKILLed.

    The one that stored it, when it has already taken the next point: it has just
    begun that one, where the other worker began its point with the first and may be
    reporting it now (killed after its result left, it counts as not killed mid-point).
    """
    killed: list[str] = []
    pids: list[int] = []
    stored_after: list[int] = []

    def kill_one(client, record) -> None:
        if killed:
            stored_after.append(record["worker"]["pid"])
            return
        processing = client.processing()
        own = record["worker"]["address"]
        busy = [own] if processing.get(own) else [w for w, keys in processing.items() if keys]
        if busy:
            killed.append(busy[0])
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            pids.append(pid)
            os.kill(pid, signal.SIGKILL)  # as the OOM killer would: no goodbye to the scheduler

    result = run_sweep(
        _spec(tmp_path),
        tmp_path / "out",
        scheduler=cluster.scheduler_address,
        progress=False,
        figures=False,
        on_stored=kill_one,
    )
    assert killed, "no worker was busy after the first point: nothing was tested"
    assert len(stored_after) == N_POINTS - 1 and pids[0] not in stored_after  # rerun elsewhere
    assert (tmp_path / "out" / "results.csv").read_text() == reference[0]
    assert len(list((tmp_path / "out" / "points").glob("*.json"))) == N_POINTS
    assert result.computed == N_POINTS


def test_sigterm_closes_the_local_cluster(tmp_path) -> None:
    """SIGTERM mid-sweep: exit 130, the stored points kept, no worker process left."""
    import subprocess
    import sys
    import time

    import psutil

    spec = _spec(tmp_path, SPEC.replace("repeats = 3", "repeats = 400"))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "spadscan.cli",
            "sweep",
            str(spec),
            "--out",
            str(tmp_path / "out"),
            "--workers",
            "1",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        workers: list[psutil.Process] = []
        while time.monotonic() < deadline and proc.poll() is None:
            workers = [
                p
                for p in psutil.Process(proc.pid).children(recursive=True)
                if "spawn_main" in " ".join(p.cmdline())
            ]
            if workers:
                break
            time.sleep(0.2)
        assert workers, "no worker process started"
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "--resume" in err
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
    assert not (tmp_path / "out" / "sweep.json").exists()


def test_local_workers_keep_glibcs_malloc_trimming(monkeypatch) -> None:
    """Dask's nanny would start the workers with MALLOC_TRIM_THRESHOLD_=65536, which
    costs a point ~15-20 % more CPU in page faults (docs/sweep.md); ours do not get it,
    and a value the user set is what they inherit."""
    from spadscan.sweep import open_engine

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with open_engine(None, 1) as (client, _):
        (seen,) = client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_").values()
    assert seen is None
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1048576")
    with open_engine(None, 1) as (client, _):
        (seen,) = client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_").values()
    assert seen == "1048576"
