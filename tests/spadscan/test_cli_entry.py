"""``spadscan.cli.entry``, the program: ``main``, then ``os._exit`` without Python's teardown.

What the teardown did that matters must still happen: the ``atexit`` functions run,
stdout is flushed whole, other threads finish (a thread pool's idle worker is told
to stop first: joined before, it waited for ever), and the exit code is ``main``'s.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

_PROGRAM = """
import atexit, sys, threading, time
import spadscan.cli as cli
atexit.register(lambda: print("atexit ran", flush=False))
returned = threading.Event()
real_main = cli.main
def main(argv=None):
    try:
        return real_main(argv)
    finally:
        returned.set()
cli.main = main  # entry calls it by this name
def late():
    returned.wait()
    time.sleep(0.2)
    print("thread finished", flush=False)
threading.Thread(target=late).start()  # not a daemon: the exit waits for it
from concurrent.futures import ThreadPoolExecutor
pool = ThreadPoolExecutor(1)  # never shut down: its idle worker must be told to stop
pool.submit(int).result()
sys.argv = ["spadscan", *{argv!r}]
cli.entry()
"""


def _program(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_PROGRAM.format(argv=argv))],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,  # a thread left waiting would keep the program from ending
    )


def test_entry_runs_atexit_waits_for_threads_and_flushes_stdout() -> None:
    proc = _program(["spad", "--cycles", "20", "--json", "-"])
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    doc = json.loads(out[: out.index("\n}") + 2])  # the command's whole document first
    assert doc["events"] >= 0
    assert out.rstrip().splitlines()[-2:] == ["thread finished", "atexit ran"]


@pytest.mark.parametrize(("argv", "code"), [(["spad", "--set", "spad.nope=1"], 2)])
def test_entry_exits_with_mains_code(argv: list[str], code: int) -> None:
    proc = _program(argv)
    assert proc.returncode == code
    assert proc.stderr.startswith("spadscan: error:") and "Traceback" not in proc.stderr
    assert proc.stdout.splitlines()[-1] == "atexit ran"
