"""What a command imports (issue 15: imports that a command does not need are not made).

Each check runs in a fresh interpreter, so ``sys.modules`` holds exactly what the
command loaded. Commands listed in ``spadscan.cli.WITHOUT_SCENES`` skip holding
trimesh back from Ctrl-C at start-up, which is safe only if they never import it:
the tests run them and check.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from spadscan import cli

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
HEAVY = ("scipy", "matplotlib", "numba", "trimesh", "OpenImageIO", "tdc", "h5py")


def _modules_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; return its JSON line (it prints one)."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


_RUN = """
import json, sys
from spadscan.cli import main
try:
    rc = main({argv!r})
except SystemExit as exc:  # --help
    rc = exc.code
print(json.dumps({{"rc": rc, "loaded": sorted({{m.split(".")[0] for m in sys.modules}}),
                  "modules": sorted(sys.modules)}}))
"""


def test_importing_the_cli_loads_no_heavy_library() -> None:
    got = _modules_after(
        """
        import json, sys
        import spadscan.cli
        print(json.dumps(sorted({m.split(".")[0] for m in sys.modules})))
        """
    )
    assert not set(HEAVY) & set(got), set(HEAVY) & set(got)


def test_a_named_command_imports_only_its_own_module() -> None:
    got = _modules_after(_RUN.format(argv=["spad", "--help"]))
    assert got["rc"] == 0
    commands = {m for m in got["modules"] if m.startswith("spadscan.commands.")}
    assert commands == {"spadscan.commands._common", "spadscan.commands.spad"}
    assert "trimesh" not in got["loaded"]


def test_a_named_command_parses_as_the_full_parser_does() -> None:
    argv = ["scan", "--out", "o", "--set", "scan.fov_x_deg=2", "--seed", "3", "--no-preview"]
    full = vars(cli.build_parser().parse_args(argv))
    only = vars(cli.build_parser("scan").parse_args(argv))
    assert {k: v for k, v in only.items() if k != "_run"} == {
        k: v for k, v in full.items() if k != "_run"
    }
    assert only["_run"].__module__ == full["_run"].__module__ == "spadscan.commands.scan"


def test_spad_loads_no_scene_library() -> None:
    """``spad`` is in WITHOUT_SCENES: running it must not import trimesh (nor matplotlib)."""
    assert "spad" in cli.WITHOUT_SCENES
    got = _modules_after(_RUN.format(argv=["spad", "--cycles", "20", "--json", os.devnull]))
    assert got["rc"] == 0
    assert "trimesh" not in got["loaded"] and "matplotlib" not in got["loaded"]


def test_scan_holds_trimesh_back_only_where_it_imports_it() -> None:
    """``scan`` imports trimesh only for a scene file or a built-in scene's first build,
    and ``spadscan.scenes`` holds Ctrl-C back there (spadscan.held): not at start-up."""
    assert "scan" in cli.SCENES_HOLD_TRIMESH
    assert cli.held_imports("scan") == ("numpy",)
    assert cli.held_imports("lab") == ("numpy", "trimesh")


def test_check_measurement_loads_a_scene_library(tmp_path: Path) -> None:
    """``check-measurement`` validates a run's scene (trimesh), so it is not in
    WITHOUT_SCENES: trimesh stays held back from Ctrl-C for it."""
    assert "check-measurement" not in cli.WITHOUT_SCENES
    sys.path.insert(0, str(Path(__file__).parent))
    try:
        from test_measurement import _measurement  # a file with every kind of run
    finally:
        sys.path.pop(0)
    from spadscan.measurement import write_measurement

    path = write_measurement(_measurement(), tmp_path / "m.h5")
    got = _modules_after(_RUN.format(argv=["check-measurement", str(path)]))
    assert got["rc"] == 0
    assert "trimesh" in got["loaded"]


# what trimesh imports (~0.3 CPU-s with it) and nothing of a scan needs
TRIMESH_SCIPY = ("scipy.spatial", "scipy.optimize", "scipy.sparse", "scipy.ndimage")
# nor what the scan's packages once imported for two constants
NOT_IN_A_SCAN = ("scipy.constants",)


def test_the_constants_are_scipys() -> None:
    """spadbase's exact SI constants are scipy.constants' (CODATA 2018) to the last bit."""
    import scipy.constants

    from spadbase.constants import C_M_S, H_J_S

    assert (H_J_S, C_M_S) == (scipy.constants.h, scipy.constants.c)


@pytest.mark.parametrize("preview", [False, True])
def test_a_scan_imports_matplotlib_only_for_its_preview(tmp_path: Path, preview: bool) -> None:
    from spadscan.scenes import load_scene

    load_scene("street")  # its cache is written (spadscan.scenes._cache), if it was not
    argv = ["scan", "--out", str(tmp_path / "o"), "-q", "--set", "scan.fov_x_deg=2"]
    argv += ["--workers", "2"] + ([] if preview else ["--no-preview"])
    got = _modules_after(_RUN.format(argv=argv))
    assert got["rc"] == 0
    # the built-in scene comes from its cache: no trimesh, nor the scipy it imports
    assert "trimesh" not in got["loaded"]
    assert not [m for m in got["modules"] if m.startswith(TRIMESH_SCIPY)]
    # h and c come from spadbase.constants (issue 15: a scan imports what it uses)
    assert not [m for m in got["modules"] if m.startswith(NOT_IN_A_SCAN)]
    assert ("matplotlib" in got["loaded"]) is preview
    assert (tmp_path / "o" / "preview.png").is_file() is preview
    assert (tmp_path / "o" / "frame.exr").is_file()
