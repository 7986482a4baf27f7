"""Issue 16: nothing lost, nothing damaged -- hostile inputs, interruptions, worker processes.

Items 2 (non-finite values), 4 (workers die with their parent), 6 (non-UTF-8
config), 7 (memory refused before the run, progress off a terminal), 8 (dead
time 0), 9 (a depth the method cannot give is not valid), 11 (SIGINT early),
12 (``--config`` layered) and 13 (meshes, warnings).
"""

from __future__ import annotations

import io
import json
import math
import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from spadbase.errors import ConfigError, ParameterError, SceneError, check_range
from spadscan.cli import main
from spadscan.config import load_config, resolve_config

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _one_line(capsys, *fragments: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    for f in fragments:
        assert f in err[0], (f, err)
    return err[0]


# ----------------------------------------------------------------------------- item 2
@pytest.mark.parametrize("text", ["inf", "-inf", "1e400", "nan", "[1.0, inf]"])
def test_non_finite_values_are_refused_at_the_check(text: str) -> None:
    with pytest.raises(ConfigError, match=r"laser\.avg_power_w"):
        resolve_config(load_config("lab", None, [f"laser.avg_power_w={text}"]))


def test_check_range_rejects_infinities() -> None:
    for v in (math.inf, -math.inf, float("1e400")):
        with pytest.raises(ParameterError, match="finite"):
            check_range("laser.avg_power_w", v, 0.0)
    check_range("brdf.gloss_exponent", math.inf, 0.0, allow_inf=True)  # an ideal mirror


def test_a_config_file_with_inf_names_key_and_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[ambient]\nirradiance_w_m2 = 1e400\n")
    with pytest.raises(ConfigError) as e:
        load_config("lab", [f], [])
    assert "ambient.irradiance_w_m2" in str(e.value) and str(f) in str(e.value)


# ----------------------------------------------------------------------------- item 6
def test_a_non_utf8_config_is_one_line(tmp_path: Path, capsys) -> None:
    f = tmp_path / "latin1.toml"
    f.write_bytes("[laser]\n# Leistung f\xfcr den Test\navg_power_w = 0.001\n".encode("latin-1"))
    assert main(["histogram", "--config", str(f)]) == 2
    _one_line(capsys, str(f), "UTF-8")
    d = tmp_path / "dir.toml"
    d.mkdir()
    assert main(["histogram", "--config", str(d)]) == 2
    _one_line(capsys, str(d), "directory")


# ----------------------------------------------------------------------------- item 12
def test_config_files_are_layered_in_order(tmp_path: Path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("[laser]\navg_power_w = 0.002\n[spad]\npdp = 0.2\n")
    b.write_text("[spad]\npdp = 0.3\n")
    cfg = resolve_config(load_config("lab", [a, b], ["spad.fill_factor=0.5"]))
    assert cfg.laser.avg_power_w == 0.002  # from A, which B does not touch
    assert cfg.spad.pdp == 0.3  # B wins over A
    assert cfg.spad.fill_factor == 0.5  # --set last
    from spadscan.cli import build_parser

    args = build_parser().parse_args(["spad", "--config", str(a), "--config", str(b)])
    from spadscan.commands._common import config_from_args

    assert config_from_args(args).spad.pdp == 0.3
    assert config_from_args(args).laser.avg_power_w == 0.002


# ----------------------------------------------------------------------------- item 8
def test_dead_time_zero_is_refused(capsys) -> None:
    assert main(["histogram", "--set", "spad.dead_time_s=0"]) == 2
    _one_line(capsys, "spad.dead_time_s", "SST")
    cfg = resolve_config(load_config("lab", None, ["spad.dead_time_s=1e-10"]))
    assert cfg.spad.dead_time_s == 1e-10  # a short one is fine


# ----------------------------------------------------------------------------- item 9
def _histogram(tmp_path: Path, distance_m: float) -> dict:
    out = tmp_path / f"h{distance_m}.json"
    args = ["histogram", "--distance-m", str(distance_m), "--signal-photons", "1"]
    assert main([*args, "--rays", "3000", "--cycles", "2000", "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_a_target_nearer_than_half_the_depth_window_is_not_valid(tmp_path: Path) -> None:
    """At 0.3 m the CMM centroid is pinned half a window (0.6 m) in: never valid."""
    near = _histogram(tmp_path, 0.3)
    for name, r in near["architectures"].items():
        assert r["valid"] is False, (name, r["range_m"])
    far = _histogram(tmp_path, 3.0)  # the rule leaves a normal target alone
    assert far["architectures"]["sst"]["valid"] is True
    assert abs(far["architectures"]["sst"]["range_m"] - 3.0) < 0.1


def test_cmm_pinned_at_either_end_is_invalid() -> None:
    """Synthetic: a pulse at bin 2 or at the last bins; the same pulse mid-window is valid."""
    import tdc
    from tdc.histogram import Histogram

    n, n_cycles = 400, 1000
    counts = np.full((3, n), 5, dtype=np.int64)
    for row, centre in ((0, 2), (1, 200), (2, n - 2)):
        lo, hi = max(centre - 3, 0), min(centre + 4, n)
        counts[row, lo:hi] += 400
    hist = Histogram(
        counts=counts,
        bin_s=250e-12,
        window_s=n * 250e-12,
        architecture="multi_event",
        n_cycles=n_cycles,
        accept_start_s=0.0,
        accept_width_s=250e-12,
    )
    est = tdc.estimate_depth(hist, tdc.DepthParams(window_s=8e-9))
    assert est.valid.tolist() == [False, True, False]


# ----------------------------------------------------------------------------- item 7
def test_an_irradiance_that_cannot_fit_is_refused_before_the_run(capsys) -> None:
    t0 = time.perf_counter()
    rc = main(["histogram", "--rays", "2000", "--set", "ambient.irradiance_w_m2=1e6"])
    assert rc == 2 and time.perf_counter() - t0 < 60
    _one_line(capsys, "ambient.irradiance_w_m2", "GiB")


def test_check_detector_load_counts_arrivals() -> None:
    from types import SimpleNamespace

    from spadscan.budget import check_detector_load

    cfg = resolve_config(load_config("lab"))
    layout = SimpleNamespace(n_spad=16)
    flux = SimpleNamespace(
        layout=layout,
        background_rate_cps=np.full(16, 1e6),
        period_s=1e-6,
        signal_photons_per_cycle=lambda: np.zeros(16),
    )
    arrivals = check_detector_load(flux, cfg.spad, 100, irradiance_w_m2=1.0)
    eta = cfg.spad.detection_efficiency
    expected = (16e6 * eta + float(np.sum(cfg.spad.dcr_per_spad(16)))) * 1e-6 * 100
    assert arrivals == pytest.approx(expected)
    with pytest.raises(ParameterError, match="ambient.irradiance_w_m2 = 1.0"):
        check_detector_load(flux, cfg.spad, 100, irradiance_w_m2=1.0, limit_bytes=10.0)


def test_progress_lines_off_a_terminal() -> None:
    from spadscan.progress import LineProgress, progress_bar

    buf = io.StringIO()
    bar = progress_bar(4, enabled=True, desc="scan", unit="columns", file=buf)
    assert isinstance(bar, LineProgress)
    bar.interval_s = 0.0
    for _ in range(4):
        bar.update(1)
    bar.close()
    lines = buf.getvalue().splitlines()
    assert lines[0] == "scan: 0/4 columns, 0 s" and lines[-1].startswith("scan: 4/4 columns")
    assert "left" in lines[1] and len(lines) == 5
    quiet = io.StringIO()
    q = progress_bar(4, enabled=False, file=quiet)
    q.update(4)
    q.close()
    assert quiet.getvalue() == ""


# ----------------------------------------------------------------------------- item 13
def test_mesh_errors_say_what_is_wrong(tmp_path: Path) -> None:
    from spadscan.scenes import load_scene

    garbage = tmp_path / "asphalt.stl"
    garbage.write_bytes(bytes(range(256)) * 12)
    with pytest.raises(SceneError) as e:
        load_scene(garbage)
    msg = str(e.value)
    assert str(garbage) in msg and "charset" not in msg and "Module" not in msg, msg
    folder = tmp_path / "car.glb"
    folder.mkdir()
    with pytest.raises(SceneError, match="is a folder"):
        load_scene(folder)
    (tmp_path / "s.toml").write_text('mesh = "car.glb"\ndefault = "asphalt"\n')
    with pytest.raises(SceneError, match="is a folder"):
        load_scene(tmp_path / "s.toml")
    box = trimesh.creation.box((1, 1, 1))
    vertices = np.array(box.vertices)
    vertices[0] = np.nan
    bad = trimesh.Trimesh(vertices=vertices, faces=box.faces, process=False)
    bad.export(tmp_path / "concrete.ply")
    with pytest.raises(SceneError, match="not finite"):
        load_scene(tmp_path / "concrete.ply")


def test_mesh_errors_of_the_power_ratio_target(tmp_path: Path) -> None:
    from raycast.brdf import lambertian
    from raycast.targets import load_mesh

    with pytest.raises(SceneError, match="is a folder"):
        load_mesh(tmp_path, lambertian(0.5))
    garbage = tmp_path / "g.stl"
    garbage.write_bytes(bytes(range(256)) * 12)
    with pytest.raises(SceneError) as e:
        load_mesh(garbage, lambertian(0.5))
    assert "charset" not in str(e.value)
    box = trimesh.creation.box((1, 1, 1))
    vertices = np.array(box.vertices)
    vertices[3] = np.nan
    trimesh.Trimesh(vertices=vertices, faces=box.faces, process=False).export(tmp_path / "n.ply")
    with pytest.raises(SceneError, match="not finite"):
        load_mesh(tmp_path / "n.ply", lambertian(0.5))


def test_warnings_print_as_one_line(capsys) -> None:
    saved = warnings.formatwarning
    try:
        main(["histogram", "--cycles", "0"])  # any run installs the format
        capsys.readouterr()
        text = warnings.formatwarning(UserWarning("target near the window end"), UserWarning,
                                      "/x/histogram.py", 12)  # fmt: skip
        assert text == "spadscan: warning: target near the window end\n"
    finally:
        warnings.formatwarning = saved


# ----------------------------------------------------------------------------- item 11, 4
def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc; no psutil)."""
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat", encoding="ascii") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                kids.append(int(entry))
    return kids


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait_gone(pids: list[int], timeout_s: float = 15.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def test_a_ctrl_c_numba_wraps_in_a_system_error_is_an_interrupt() -> None:
    """A Ctrl-C whose handler runs while a numba kernel boxes its results comes back as a
    SystemError caused by the KeyboardInterrupt (seen on tdc.group_edges: a traceback,
    exit 1); only that one counts as an interrupt."""
    from spadscan.cli import _interrupted

    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("CPUDispatcher(...) returned a result with an exception set") from ki
    except SystemError as exc:
        assert _interrupted(exc)
    assert not _interrupted(SystemError("a real one"))


def _cpu_s(pid: int) -> float:
    """A live process's user + system CPU seconds, from ``/proc/PID/stat`` (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _boot_cpu_s() -> float:
    """CPU seconds that starting the interpreter and importing ``spadscan.cli`` take."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", "import spadscan.cli"], env=ENV, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _interrupt_histogram(boot_cpu_s: float, delay_s: float) -> tuple[int, str]:
    proc = subprocess.Popen(
        # a run far longer than the delays (~30 s of CPU), so the signal never lands after its end
        [sys.executable, "-m", "spadscan.cli", "histogram", "--rays", "20000",
         "--cycles", "3000000"],
        env=ENV,
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        # as a terminal's foreground command: a suite started in the background (`cmd &`
        # in a script) inherits SIGINT ignored, and Python then leaves it ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    # The child's own CPU time, not the wall clock, says when it has done the work of
    # reaching ``spadscan.cli``: a load spike once stretched its start past a wall-clock
    # estimate, and the signal then killed it before any handler of ours existed (-2).
    deadline = time.monotonic() + 60
    while _cpu_s(proc.pid) < boot_cpu_s and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.mark.parametrize("delay_s", [0.5, 1.5])
def test_sigint_while_starting_is_one_line(delay_s: float) -> None:
    """Ctrl-C in the first ~2 s: while the commands import (trimesh used to swallow
    it, or turn it into a TypeError traceback) or as the run starts.

    The delay counts from the moment the child has spent the CPU time that reaching
    ``spadscan.cli`` takes (measured here): before that no program can hold a Ctrl-C back.
    CPU time, unlike wall time, does not stretch with the machine's load.
    """
    code, err = _interrupt_histogram(_boot_cpu_s(), delay_s)
    assert "Traceback" not in err, err
    assert code == 130 and err.strip() == "spadscan: interrupted", (code, err)


def test_a_ctrl_c_inside_a_ctypes_callback_is_raised_after_it(capsys) -> None:
    """numba's cache hooks are ctypes callbacks, run as each kernel loads (the run's first
    seconds): a ``KeyboardInterrupt`` raised in one cannot leave it and was printed as
    "Exception ignored ... Traceback" while the run went on (seen once at load 15)."""
    import ctypes
    import functools

    from spadscan import cli

    def hook_of_numba() -> None:
        raise KeyboardInterrupt  # as the SIGINT handler does, wherever Python runs

    callback = ctypes.CFUNCTYPE(None)(hook_of_numba)
    before = sys.unraisablehook, signal.getsignal(signal.SIGINT)
    sys.unraisablehook = functools.partial(cli._redeliver_interrupts, previous=before[0])
    signal.signal(signal.SIGINT, signal.default_int_handler)  # an xdist worker may ignore it
    try:
        with pytest.raises(KeyboardInterrupt):
            callback()
            time.sleep(10)  # the signal comes again and its handler raises in here
    finally:
        sys.unraisablehook = before[0]
        signal.signal(signal.SIGINT, before[1])
    assert "Traceback" not in capsys.readouterr().err


SLOW_SCAN = [
    "scan",
    "--set",
    "scan.fov_x_deg=2",
    "--set",
    "numerics.rays=1000",
    "--set",
    "scan.frame_rate_hz=0",
    "--set",
    "scan.cycles_per_position=200000",
    "--set",
    "ambient.irradiance_w_m2=0",
    "--workers",
    "2",
    "--no-preview",
    "-q",
]


def _start_scan(tmp_path: Path) -> tuple[subprocess.Popen, list[int]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "spadscan.cli", *SLOW_SCAN, "--out", str(tmp_path / "o")],
        env=ENV,
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        start_new_session=True,  # the test's own process group stays out of it
    )
    deadline = time.monotonic() + 120
    kids: list[int] = []
    while time.monotonic() < deadline and len(kids) < 2:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.2)
        kids = _children(proc.pid)
    assert len(kids) == 2, kids
    return proc, kids


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_with_the_main_process(tmp_path: Path, sig: int) -> None:
    proc, kids = _start_scan(tmp_path)
    os.kill(proc.pid, sig)
    try:
        _, err = proc.communicate(timeout=30)
        left = _wait_gone(kids)
    finally:
        for k in kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)
    assert left == [], f"workers {left} outlived their parent"
    if sig == signal.SIGTERM:  # handled: one line, exit 130, temporaries gone
        assert proc.returncode == 130 and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1, err
        leftovers = [p.name for p in (tmp_path / "o").rglob(".*.part")]
        assert leftovers == []


def test_a_second_process_on_the_same_folder_is_refused(tmp_path: Path, capsys) -> None:
    """Two real processes (item 10): the second names the folder and the first one's pid."""
    proc, kids = _start_scan(tmp_path)
    try:
        rc = main(["scan", "--out", str(tmp_path / "o"), "-q", "--set", "scan.fov_x_deg=2"])
        line = _one_line(capsys, str(tmp_path / "o"), f"pid {proc.pid}", "in use")
        assert rc == 2, line
    finally:
        os.kill(proc.pid, signal.SIGTERM)
        proc.communicate(timeout=30)
        _wait_gone(kids)
    assert proc.returncode == 130  # the first run was not disturbed until stopped


def test_spawned_pool_workers_die_with_their_parent(tmp_path: Path) -> None:
    """The lab's pool (spawn) uses the same initializer: SIGKILL the parent, the worker goes."""
    script = textwrap.dedent(
        """
        import os, sys, time
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context
        from spadscan.workers import worker_init

        if __name__ == "__main__":
            pool = ProcessPoolExecutor(1, mp_context=get_context("spawn"),
                                       initializer=worker_init, initargs=(os.getpid(),))
            pid = pool.submit(os.getpid).result()
            pool.submit(time.sleep, 600)
            print(pid, flush=True)
            time.sleep(600)
        """
    )
    f = tmp_path / "pool.py"
    f.write_text(script)
    proc = subprocess.Popen([sys.executable, str(f)], env=ENV, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    worker = int(proc.stdout.readline())
    assert _alive(worker)
    proc.kill()
    proc.wait(30)
    left = _wait_gone([worker])
    if left:
        os.kill(worker, signal.SIGKILL)
    assert left == []


def test_an_ignored_sigint_stays_ignored_while_starting() -> None:
    """A background job of a script (`cmd &`) starts with SIGINT ignored; the start-up
    hold-back must not turn a SIGINT it receives into an interrupt (it did: any SIGINT in
    the first ~0.5 s ended such a job with exit 130)."""
    from spadscan.cli import _start

    def build() -> str:
        os.kill(os.getpid(), signal.SIGINT)  # lands inside the hold-back
        return "parser"

    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert _start(build) == "parser"
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
    # and a SIGINT that is not ignored is still held back, then raised (set here: a suite
    # started as a script's background job runs with SIGINT ignored from the start)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            _start(build)
    finally:
        signal.signal(signal.SIGINT, before)


def test_python_m_keeps_130_after_an_interrupt_left_generated_code(tmp_path: Path) -> None:
    """A Ctrl-C that ``main`` handled (printed, 130) must not come back as death by
    SIGINT under ``python -m``: CPython marks a ``KeyboardInterrupt`` that left an
    ``exec`` of a string as unhandled, whoever caught it (seen once in ~50 Ctrl-Cs of
    ``histogram``: "spadscan: interrupted" on stderr and return code -2)."""
    (tmp_path / "interrupted_in_exec.py").write_text(
        "import spadscan.cli as cli\n"
        "def handled_interrupt():\n"
        "    try:\n"
        "        exec('raise KeyboardInterrupt')  # the interrupt inside generated code\n"
        "    except KeyboardInterrupt:\n"
        "        return 130\n"
        "cli.main = handled_interrupt\n"
        "cli.run_as_main()\n"
    )
    env = {**ENV, "PYTHONPATH": os.pathsep.join([str(tmp_path), ENV.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-m", "interrupted_in_exec"], env=env, capture_output=True, text=True
    )
    assert done.returncode == 130, (done.returncode, done.stderr)
