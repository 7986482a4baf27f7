"""``spadscan compile``: afterwards a new process finds every kernel of scan and spad compiled."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from spadscan.cli import main
from spadscan.jit_cache import SCAN_KERNELS, SPAD_KERNELS

ROOT = Path(__file__).resolve().parents[2]


def test_after_compile_a_new_process_compiles_nothing(capsys):
    """The promise of the README's install line: once it ran (here, or earlier in the
    suite's cache), the next process loads every kernel and compiles none itself."""
    assert main(["compile", "-q"]) == 0
    assert capsys.readouterr().out == ""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    code = "import sys; from spadscan.cli import main; sys.exit(main(['compile']))"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr
    n = len({*SCAN_KERNELS, *SPAD_KERNELS})
    first, last = out.stdout.strip().splitlines()
    assert first == f"spadscan: checking the {n} compiled kernels of scan and spad..."
    assert last.startswith("spadscan: done in ")
    assert "; 0 kernels compiled in this process)" in last and "still cold" not in last


def test_bad_config_one_line_exit_2(capsys):
    assert main(["compile", "--set", "scan.bogus=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("spadscan: error: unknown key scan.bogus") and err.count("\n") == 1
