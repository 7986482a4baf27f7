"""``spadscan scan`` end to end: its files, and bad input (exit 2, one line, nothing left)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spadscan.cli import main

ARCHS = ("first_photon", "coincidence", "multi_event", "sst")
SMALL = [
    "--set",
    "scan.fov_x_deg=2",
    "--set",
    "numerics.rays=1000",
    "--set",
    "scan.cycles_per_position=20",
    "-q",
]


@pytest.fixture(scope="module")
def street_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scan") / "out"
    assert main(["scan", "--out", str(out), "--save-histograms", *SMALL]) == 0
    return out


def test_frame_exr_has_the_named_channels(street_out: Path) -> None:
    from spadscan.outputs import read_frame_exr

    ch = read_frame_exr(street_out / "frame.exr")
    expected = {"truth.Z", "truth.reflectivity", "truth.object_id"} | {
        f"{a}.{k}" for a in ARCHS for k in ("Z", "intensity", "valid")
    }
    assert set(ch) == expected
    for name, arr in ch.items():
        assert arr.shape == (30, 4) and arr.dtype == np.float32, name
    truth = ch["truth.Z"]
    assert np.isfinite(truth).any() and np.nanmax(truth) < 200.0
    for a in ARCHS:  # an estimate exists exactly where it is valid
        valid = ch[f"{a}.valid"] > 0.5
        assert np.array_equal(np.isfinite(ch[f"{a}.Z"]), valid)


def test_point_clouds_and_metrics(street_out: Path) -> None:
    import trimesh

    from spadscan.outputs import read_frame_exr, read_points_ply

    ch = read_frame_exr(street_out / "frame.exr")
    metrics = json.loads((street_out / "metrics.json").read_text())
    for key in (
        "config",
        "scene",
        "frame_shape",
        "cycles_per_position",
        "elapsed_s",
        "avalanches",
        "peak_memory_mb",
        "architectures",
    ):
        assert key in metrics
    assert metrics["scene"] == "street" and metrics["frame_shape"] == [30, 4]
    assert metrics["cycles_per_position"] == 20 and metrics["avalanches"] > 0
    for a in ARCHS:
        m = metrics["architectures"][a]
        for key in ("within_15cm_fraction", "valid_fraction", "rmse_m", "bias_m"):
            assert key in m
        assert m["valid_fraction"] == pytest.approx(np.mean(ch[f"{a}.valid"] > 0.5))
        loaded = trimesh.load(street_out / f"points_{a}.ply")
        pts, intensity = read_points_ply(street_out / f"points_{a}.ply")
        n_valid = int(np.sum(ch[f"{a}.valid"] > 0.5))
        assert len(pts) == len(intensity) == n_valid
        if n_valid:
            assert len(loaded.vertices) == n_valid
            # each point lies at its estimated range from the pupil
            ranges = np.sort(np.linalg.norm(pts, axis=1))
            est = np.sort(ch[f"{a}.Z"][ch[f"{a}.valid"] > 0.5])
            np.testing.assert_allclose(ranges, est, rtol=1e-5)
    assert (street_out / "preview.png").stat().st_size > 10_000
    assert not (street_out / "columns").exists()


def test_histogram_cube_is_chunked_by_column(street_out: Path) -> None:
    import h5py

    from spadscan.outputs import read_cube

    cube = read_cube(street_out / "histograms.h5")
    assert cube["done"].all()
    with h5py.File(street_out / "histograms.h5", "r") as fh:
        for a in ARCHS:
            ds = fh["histograms"][a]
            assert ds.shape[:2] == (4, 30) and ds.chunks == (1, 30, ds.shape[2])
            assert ds[...].sum() > 0


def _write_plane_scene(folder: Path, material: str) -> Path:
    import trimesh

    plane = trimesh.creation.box(extents=(40.0, 40.0, 0.1))
    plane.apply_translation((0.0, 0.0, 12.0))
    mesh = folder / "wall.ply"
    plane.export(mesh)
    toml = folder / "wall.toml"
    toml.write_text(f'mesh = "wall.ply"\ndefault = "{material}"\n')
    return toml


def test_scene_file_scan(tmp_path: Path) -> None:
    """A mesh with a TOML mapping: the wall's material reaches the truth, its geometry the

    range (the wall's face at z = 11.95 m: range 11.95 / d_z along each centre ray),
    and at ~3 photons per cycle sst ranges far more of it than first_photon, which
    the 10 klux background on 16 SPADs blinds."""
    from spadscan.outputs import read_frame_exr

    toml = _write_plane_scene(tmp_path, "grey_target")
    out = tmp_path / "out"
    assert main(["scan", "--scene", str(toml), "--out", str(out), "--no-preview", *SMALL]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scene"] == "wall"
    ch = read_frame_exr(out / "frame.exr")
    np.testing.assert_allclose(ch["truth.reflectivity"], 0.5, rtol=1e-6)
    # the central macro-pixels: column at 0.25 deg, row at tan = half a macro-pixel / f
    t_e = 30e-6 / 6.875e-3
    nearest = 11.95 * np.sqrt(1 + t_e**2) / np.cos(np.deg2rad(0.25))
    assert np.nanmin(ch["truth.Z"]) == pytest.approx(nearest, rel=1e-6)
    archs = metrics["architectures"]
    assert archs["sst"]["within_15cm_fraction"] > 0.5
    assert archs["first_photon"]["within_15cm_fraction"] < 0.1


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "spadscan.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize(
    "case",
    [
        "missing_scene",
        "unparsable_scene",
        "unknown_material",
        "vkitti_missing_png",
        "unwritable_out",
        "repetition_rate",
        "negative_seed",
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path: Path, case: str) -> None:
    out = tmp_path / "out"
    args = ["scan", "--out", str(out), *SMALL]
    if case == "missing_scene":
        args += ["--scene", str(tmp_path / "nowhere.glb")]
        fragment = "nowhere.glb"
    elif case == "unparsable_scene":
        bad = tmp_path / "broken.ply"
        bad.write_bytes(b"ply\nformat nonsense\n\x00\x01")
        args += ["--scene", str(bad)]
        fragment = "broken"
    elif case == "unknown_material":
        args += ["--scene", str(_write_plane_scene(tmp_path, "unobtainium"))]
        fragment = "unobtainium"
    elif case == "vkitti_missing_png":
        folder = tmp_path / "vkitti"
        folder.mkdir()
        (folder / "colors.txt").write_text("Category r g b\nRoad 100 60 100\n")
        args += ["--scene", str(folder)]
        fragment = "vkitti"
    elif case == "unwritable_out":
        blocker = tmp_path / "file"
        blocker.write_text("x")
        out = blocker / "out"
        args[2] = str(out)
        fragment = "--out"
    elif case == "negative_seed":
        args += ["--seed", "-1"]
        fragment = "--seed"
    else:
        args += ["--set", "scan.fov_x_deg=96", "--set", "scan.cycles_per_position=200"]
        fragment = "laser.rep_rate_hz"
    res = _cli(args, tmp_path)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert fragment in lines[0]
    assert not (out / "metrics.json").exists() and not (out / "frame.exr").exists()


def test_summary_keeps_its_columns_when_a_figure_is_missing():
    """An architecture without valid pixels has no bias or RMSE: "-" in its column."""
    from spadscan.commands.scan import summary_lines

    arch = {"within_15cm_fraction": 0.0, "valid_fraction": 0.0, "bias_m": None, "rmse_m": None}
    full = {"within_15cm_fraction": 0.2, "valid_fraction": 0.2, "bias_m": -0.06, "rmse_m": 1.2}
    lines = summary_lines({"architectures": {"first_photon": arch, "sst": full}})
    assert len({len(line) for line in lines}) == 1
    assert lines[1].split() == ["first_photon", "0.000", "0.000", "-", "-"]
