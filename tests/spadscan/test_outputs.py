"""The writers and frame metrics of ``spadscan scan`` (spadscan.outputs, issue 5)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import OpenImageIO as oiio
import pytest
import trimesh

from spadbase.errors import SpadscanError
from spadscan.outputs import (
    HistogramCube,
    OutputError,
    architecture_metrics,
    frame_cloud,
    frame_points,
    histogram_attrs,
    read_cube,
    read_frame_exr,
    read_points_ply,
    shown_range_m,
    within_tolerance_mask,
    write_frame_exr,
    write_points_ply,
    write_preview,
)
from spadscan.outputs import exr as exr_module
from spadscan.outputs.preview import _cloud_panel, _Layout, _ticks_in_view

ROWS, COLS = 30, 192
ARCHS = ("first_photon", "coincidence", "multi_event", "sst")


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".part"))


def _directions(rows: int = ROWS, cols: int = COLS, fov_deg=(96.0, 15.0)) -> np.ndarray:
    """Unit rays of a 0.5 deg grid, OpenCV axes (+x right, +y down, +z forward)."""
    az = np.deg2rad((np.arange(cols) + 0.5) / cols * fov_deg[0] - fov_deg[0] / 2)
    el = np.deg2rad(fov_deg[1] / 2 - (np.arange(rows) + 0.5) / rows * fov_deg[1])
    a, e = np.meshgrid(az, el)
    return np.stack([np.sin(a) * np.cos(e), -np.sin(e), np.cos(a) * np.cos(e)], axis=-1)


@pytest.fixture(scope="module")
def frame_channels() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(5)
    truth = rng.uniform(1.0, 200.0, (ROWS, COLS))
    truth[:4] = np.nan  # sky in the top rows
    channels = {
        "truth.Z": truth,
        "truth.reflectivity": rng.uniform(0, 1, (ROWS, COLS)),
        "truth.object_id": rng.integers(0, 40, (ROWS, COLS)).astype(float),
    }
    for arch in ARCHS:
        valid = rng.random((ROWS, COLS)) < 0.6
        channels[f"{arch}.Z"] = np.where(valid, truth + rng.normal(0, 0.1, truth.shape), np.nan)
        channels[f"{arch}.intensity"] = rng.gamma(2.0, 10.0, (ROWS, COLS)).astype(np.float32)
        channels[f"{arch}.valid"] = valid
    return channels


# -- EXR --------------------------------------------------------------------------------
def test_exr_round_trip_named_float32_channels(tmp_path, frame_channels):
    path = tmp_path / "frame.exr"
    write_frame_exr(path, frame_channels, attrs={"seed": 7, "scene": "street"})
    back = read_frame_exr(path)
    assert set(back) == set(frame_channels)
    for name, want in frame_channels.items():
        got = back[name]
        assert got.dtype == np.float32 and got.shape == (ROWS, COLS)
        np.testing.assert_array_equal(got, np.asarray(want).astype(np.float32))  # NaN == NaN
    assert np.isnan(back["truth.Z"][:4]).all()
    assert set(np.unique(back["sst.valid"])) <= {0.0, 1.0}
    spec = oiio.ImageInput.open(str(path)).spec()
    assert spec.getattribute("spadscan:seed") == 7
    assert spec.getattribute("spadscan:scene") == "street"
    assert _leftovers(tmp_path) == []


def test_exr_failing_write_leaves_nothing_under_the_final_name(
    tmp_path, frame_channels, monkeypatch
):
    class FailingOutput:
        """The real OpenEXR writer, dying after it has opened (created) the file."""

        def __init__(self) -> None:
            self._real = oiio.ImageOutput.create("openexr")

        def open(self, name, spec):
            return self._real.open(name, spec)

        def write_image(self, pixels):
            self._real.write_scanline(0, 0, pixels[0])
            raise RuntimeError("disk full")

    fake = SimpleNamespace(
        ImageSpec=oiio.ImageSpec,
        geterror=oiio.geterror,
        ImageOutput=SimpleNamespace(create=lambda fmt: FailingOutput()),
    )
    monkeypatch.setattr(exr_module, "oiio", fake)
    path = tmp_path / "frame.exr"
    with pytest.raises(RuntimeError, match="disk full"):
        write_frame_exr(path, frame_channels)
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []

    # a previous complete file survives a failed rewrite
    monkeypatch.undo()
    write_frame_exr(path, {"a.Z": np.ones((ROWS, COLS))})
    monkeypatch.setattr(exr_module, "oiio", fake)
    with pytest.raises(RuntimeError):
        write_frame_exr(path, frame_channels)
    monkeypatch.undo()
    assert list(read_frame_exr(path)) == ["a.Z"]
    assert _leftovers(tmp_path) == []


def test_exr_bad_input(tmp_path):
    with pytest.raises(OutputError, match="cannot write"):
        write_frame_exr(tmp_path / "missing" / "frame.exr", {"a": np.zeros((2, 3))})
    with pytest.raises(ValueError, match="shape"):
        write_frame_exr(tmp_path / "f.exr", {"a": np.zeros((2, 3)), "b": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="at least one"):
        write_frame_exr(tmp_path / "f.exr", {})
    with pytest.raises(OutputError, match="cannot read"):
        read_frame_exr(tmp_path / "nothing.exr")
    assert issubclass(OutputError, SpadscanError)


# -- PLY --------------------------------------------------------------------------------
def test_frame_points_is_range_times_direction_in_pixel_order():
    d = np.zeros((2, 2, 3))
    d[..., 2] = 1.0
    d[0, 1] = (0.6, 0.0, 0.8)
    r = np.array([[10.0, 5.0], [np.nan, 2.0]])
    keep = np.array([[True, True], [False, True]])
    np.testing.assert_allclose(frame_points(r, d, keep), [[0, 0, 10], [3, 0, 4], [0, 0, 2]])
    with pytest.raises(ValueError, match="non-finite"):
        frame_points(r, d, np.ones((2, 2), bool))
    pts, inten = frame_cloud(r, d, np.ones((2, 2), bool), np.array([[1.0, 2.0], [3.0, 4.0]]))
    np.testing.assert_allclose(pts, [[0, 0, 10], [3, 0, 4], [0, 0, 2]])
    np.testing.assert_array_equal(inten, [1.0, 2.0, 4.0])
    with pytest.raises(ValueError, match="unit"):
        frame_points(r, 2.0 * d, keep)
    with pytest.raises(ValueError, match="directions"):
        frame_points(r, d[:, :1], keep)


def test_ply_round_trip_through_trimesh_load(tmp_path):
    rng = np.random.default_rng(1)
    rng_m = rng.uniform(2.0, 200.0, (ROWS, COLS))
    keep = rng.random((ROWS, COLS)) < 0.7
    points = frame_points(rng_m, _directions(), keep)
    intensity = rng.gamma(2.0, 30.0, points.shape[0])
    path = tmp_path / "points_sst.ply"
    write_points_ply(path, points, intensity)

    cloud = trimesh.load(path)
    assert isinstance(cloud, trimesh.PointCloud)
    np.testing.assert_array_equal(cloud.vertices, points.astype(np.float32))
    raw = cloud.metadata["_ply_raw"]["vertex"]["data"]
    assert raw.dtype.names == ("x", "y", "z", "intensity")
    np.testing.assert_array_equal(raw["intensity"], intensity.astype(np.float32))
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")

    pts, inten = read_points_ply(path)
    np.testing.assert_array_equal(pts, points.astype(np.float32))
    np.testing.assert_array_equal(inten, intensity.astype(np.float32))
    assert _leftovers(tmp_path) == []


def test_ply_empty_cloud_and_bad_input(tmp_path):
    write_points_ply(tmp_path / "e.ply", np.zeros((0, 3)), np.zeros(0))
    pts, inten = read_points_ply(tmp_path / "e.ply")
    assert pts.shape == (0, 3) and inten.shape == (0,)
    with pytest.raises(ValueError, match="intensity"):
        write_points_ply(tmp_path / "x.ply", np.zeros((3, 3)), np.zeros(2))
    with pytest.raises(OutputError):
        write_points_ply(tmp_path / "missing" / "x.ply", np.zeros((3, 3)), np.zeros(3))


# -- metrics ----------------------------------------------------------------------------
TRUTH = np.array([[10.0, 20.0, np.nan, 250.0], [5.0, 30.0, 40.0, 60.0]])
RANGE = np.array([[10.10, 20.15, 50.0, 100.0], [5.0, 31.0, np.nan, 60.2]])
VALID = np.array(
    [[True, True, True, False], [False, True, True, True]]
)  # (1, 2) valid but NaN range: not a return
RHO = np.array([[0.05, 0.5, np.nan, 0.9], [0.9, 0.05, 0.2, 0.7]])


def test_metrics_hand_computed():
    m = architecture_metrics(TRUTH, RANGE, VALID, max_range_m=200.0, truth_reflectivity=RHO)
    # surface: 10, 20, 5, 30, 40, 60 (NaN = sky, 250 m beyond range); returns: (0,0) (0,1)
    # (0,2) (1,1) (1,3); errors on surface returns 0.10, 0.15 (at the tolerance), 1.0, 0.2
    assert m["n_pixels"] == 8 and m["n_surface_pixels"] == 6
    assert m["n_valid"] == 5 and m["valid_fraction"] == 5 / 8
    assert m["n_detected"] == 4 and m["detected_fraction"] == 4 / 6
    assert m["n_within_tolerance"] == 2
    assert m["within_15cm_fraction"] == pytest.approx(2 / 6)
    assert m["within_tolerance_fraction"] == pytest.approx(2 / 6)
    assert m["n_false_alarms"] == 1 and m["false_alarm_fraction"] == 0.5
    errors = np.array([0.10, 0.15, 1.0, 0.2])
    assert m["bias_m"] == pytest.approx(errors.mean())
    assert m["rmse_m"] == pytest.approx(np.sqrt(np.mean(errors**2)))
    assert m["median_abs_error_m"] == pytest.approx(0.175)
    assert m["within_tolerance_bias_m"] == pytest.approx(0.125)
    assert m["within_tolerance_rmse_m"] == pytest.approx(np.sqrt((0.01 + 0.0225) / 2))

    by_range = [
        (
            b["range_min_m"],
            b["range_max_m"],
            b["n_surface_pixels"],
            b["detected_fraction"],
            b["within_tolerance_fraction"],
        )
        for b in m["within_tolerance_by_range"]
    ]
    assert by_range == [
        (0.0, 25.0, 3, pytest.approx(2 / 3), pytest.approx(2 / 3)),
        (25.0, 50.0, 2, 0.5, 0.0),
        (50.0, 100.0, 1, 1.0, 0.0),
        (100.0, 150.0, 0, None, None),
        (150.0, 200.0, 0, None, None),
    ]
    by_rho = [
        (
            b["reflectivity_min"],
            b["reflectivity_max"],
            b["n_surface_pixels"],
            b["detected_fraction"],
            b["within_tolerance_fraction"],
        )
        for b in m["within_tolerance_by_reflectivity"]
    ]
    assert by_rho == [
        (0.0, 0.1, 2, 1.0, 0.5),
        (0.1, 0.3, 1, 0.0, 0.0),
        (0.3, 0.6, 1, 1.0, 1.0),
        (0.6, None, 2, 0.5, 0.0),
    ]
    json.dumps(m, allow_nan=False)  # JSON-ready: no NaN, no numpy scalars


def test_metrics_tolerance_is_inclusive_and_tighter_tolerance_changes_only_its_key():
    t = np.array([[100.0, 100.0, 2.0]])
    r = np.array([[100.15, 100.1502, 2.0 - 0.15]])
    v = np.ones_like(t, dtype=bool)
    np.testing.assert_array_equal(
        within_tolerance_mask(t, r, v, max_range_m=200.0), [[True, False, True]]
    )
    m = architecture_metrics(TRUTH, RANGE, VALID, max_range_m=200.0, tolerance_m=0.12)
    assert m["within_15cm_fraction"] == pytest.approx(2 / 6)
    assert m["within_tolerance_fraction"] == pytest.approx(1 / 6)
    assert "within_tolerance_by_reflectivity" not in m


def test_metrics_without_surfaces_or_returns():
    sky = np.full((3, 4), np.nan)
    m = architecture_metrics(sky, sky, np.zeros((3, 4), bool), max_range_m=200.0)
    assert m["within_15cm_fraction"] is None and m["rmse_m"] is None and m["bias_m"] is None
    assert m["valid_fraction"] == 0.0 and m["false_alarm_fraction"] == 0.0
    m = architecture_metrics(TRUTH, RANGE, np.zeros_like(VALID), max_range_m=200.0)
    assert m["within_15cm_fraction"] == 0.0 and m["rmse_m"] is None
    lab = architecture_metrics(TRUTH, RANGE, VALID, max_range_m=15.0)
    assert [(b["range_min_m"], b["range_max_m"]) for b in lab["within_tolerance_by_range"]] == [
        (0.0, 15.0)
    ]
    with pytest.raises(ValueError, match="shapes"):
        architecture_metrics(TRUTH, RANGE[:, :2], VALID, max_range_m=200.0)


def test_shown_range_is_the_estimate_within_tolerance_else_max_range():
    shown = shown_range_m(TRUTH, RANGE, VALID, max_range_m=200.0)
    np.testing.assert_array_equal(
        shown, [[10.10, 20.15, 200.0, 200.0], [200.0, 200.0, 200.0, 200.0]]
    )


# -- preview ----------------------------------------------------------------------------
def test_preview_writes_a_png_of_the_expected_size(tmp_path, frame_channels):
    d = _directions()
    truth = frame_channels["truth.Z"]
    estimates, points = {}, {}
    for arch in ARCHS:
        r, v = frame_channels[f"{arch}.Z"], frame_channels[f"{arch}.valid"]
        inten = frame_channels[f"{arch}.intensity"]
        estimates[arch] = (r, v, inten)
        points[arch] = frame_cloud(r, d, v, inten)
    points["truth"] = frame_cloud(truth, d, np.isfinite(truth), np.ones_like(truth))
    path = tmp_path / "preview.png"
    write_preview(path, truth, estimates, points, title="test frame", fov_deg=(96.0, 15.0))
    assert path.stat().st_size > 10_000
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    inp.close()
    layout = _Layout.of(1 + len(ARCHS), 96.0 / 15.0, True, True)
    assert abs(spec.width - layout.width_in * 100) <= 1
    assert abs(spec.height - layout.height_in * 100) <= 1
    assert spec.width > 2 * spec.height / (1 + len(ARCHS))  # wide strips
    assert _leftovers(tmp_path) == []


def test_preview_without_points_or_surfaces(tmp_path):
    sky = np.full((4, 10), np.nan)
    path = tmp_path / "p.png"
    write_preview(path, sky, {"sst": (sky, np.zeros((4, 10), bool), sky)}, {})
    assert oiio.ImageInput.open(str(path)).spec().width > 0
    with pytest.raises(ValueError, match="shape"):
        write_preview(path, sky, {"sst": (sky[:2], sky[:2], sky[:2])}, {})


def _agg(width_in: float = 4.0, height_in: float = 3.0, dpi: float = 100.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def test_cloud_panel_puts_points_where_the_linear_map_says_and_clips_the_rest():
    # the Axes-free panel must show what an Axes with these limits shows: a point at
    # (u, v) lands at rect_x + (u - u0) / (u1 - u0) * rect_w (figure fractions), v alike
    fig = _agg()
    rect, ulim, vlim = (0.2, 0.3, 0.5, 0.4), (-1.0, 3.0), (10.0, 12.0)
    pts = np.array([[0.0, 11.0], [2.5, 10.5], [5.0, 11.0]])  # the last one is outside
    art = _cloud_panel(fig, rect, ulim, vlim, (pts[:, 0], pts[:, 1], np.array([1.0, 2.0, 3.0])))
    assert art is not None
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    h, w = rgb.shape[:2]
    background = np.array([26, 26, 26])  # facecolor "0.1"

    def window(fx: float, fy: float) -> np.ndarray:  # 5 x 5 pixels around a point
        r, c = int(round((1.0 - fy) * h)), int(round(fx * w))
        return rgb[r - 2 : r + 3, c - 2 : c + 3].reshape(-1, 3)

    for u, v in pts[:2]:
        fx = rect[0] + (u - ulim[0]) / (ulim[1] - ulim[0]) * rect[2]
        fy = rect[1] + (v - vlim[0]) / (vlim[1] - vlim[0]) * rect[3]
        assert np.abs(window(fx, fy) - background).max() > 40, (u, v)
    assert np.abs(window(0.25, 0.65) - background).max() == 0  # inside, no point
    # u = 5 maps to fx = 0.2 + 1.5 * 0.5 = 0.95, beyond the panel's right edge at 0.7:
    # clipped, white there
    assert (window(0.95, 0.5) == 255).all()
    assert _cloud_panel(fig, rect, ulim, vlim, None) is None


@pytest.mark.parametrize("inverted", [False, True])
def test_ticks_in_view_are_the_default_locators_inside_the_view(inverted):
    fig = _agg(7.0, 1.2)
    ax = fig.add_axes((0.1, 0.2, 0.8, 0.7))
    extent = (-48.0, 48.0, 7.5, -7.5) if inverted else (-48.0, 48.0, -7.5, 7.5)
    ax.imshow(np.zeros((30, 192)), extent=extent, aspect="auto")
    for axis in (ax.xaxis, ax.yaxis):
        default = np.asarray(axis.get_major_locator()())
        lo, hi = sorted(axis.get_view_interval())
        kept = _ticks_in_view(axis)
        assert set(kept) == {t for t in default if lo <= t <= hi}
        assert len(kept) < len(default)  # the locator also returns positions outside


# -- histogram cube ---------------------------------------------------------------------
CUBE_ARCHS = ("first_photon", "sst")
N_COLS, N_ROWS, N_BINS = 5, 3, 7


def _column(j: int, arch: str) -> np.ndarray:
    return (
        np.arange(N_ROWS * N_BINS).reshape(N_ROWS, N_BINS) * (j + 1) + CUBE_ARCHS.index(arch)
    ).astype(np.int64)


def _attrs() -> dict:
    hist = SimpleNamespace(
        architecture="sst",
        bin_s=250e-12,
        window_s=N_BINS * 250e-12,
        offset_s=2e-9,
        accept_start_s=-4e-9,
        accept_width_s=4e-9,
        max_per_cycle=0,
        n_cycles=100,
    )
    return {
        "seed": 3,
        "config_json": '{"tdc": {"bin_s": 2.5e-10}}',
        "first_photon": {"bin_s": 250e-12, "window_s": N_BINS * 250e-12, "offset_s": 0.0},
        "sst": histogram_attrs(hist),
    }


def _create(path: Path) -> HistogramCube:
    return HistogramCube.create(path, CUBE_ARCHS, N_COLS, N_ROWS, N_BINS, np.uint32, _attrs())


def test_cube_create_write_resume_read(tmp_path):
    path = tmp_path / "histograms.h5"
    with _create(path) as cube:
        assert cube.missing_columns().tolist() == [0, 1, 2, 3, 4]
        for j in (0, 3):
            cube.write_column(j, {a: _column(j, a) for a in CUBE_ARCHS})
    with h5py.File(path, "r") as f:
        for arch in CUBE_ARCHS:
            ds = f["histograms"][arch]
            assert ds.shape == (N_COLS, N_ROWS, N_BINS) and ds.dtype == np.uint32
            assert ds.chunks == (1, N_ROWS, N_BINS)
            assert ds.compression == "gzip"

    with HistogramCube.open_existing(path) as cube:
        assert cube.architectures == CUBE_ARCHS
        assert cube.done.tolist() == [True, False, False, True, False]
        for j in cube.missing_columns():
            cube.write_column(int(j), {a: _column(int(j), a) for a in CUBE_ARCHS})
        assert cube.is_complete
        np.testing.assert_array_equal(cube.read_column(4)["sst"], _column(4, "sst"))

    data = read_cube(path)
    assert data["architectures"] == CUBE_ARCHS and data["done"].all()
    for arch in CUBE_ARCHS:
        want = np.stack([_column(j, arch) for j in range(N_COLS)])
        np.testing.assert_array_equal(data["histograms"][arch], want)
    assert data["attrs"]["seed"] == 3 and data["attrs"]["config_json"].startswith("{")
    assert data["attrs"]["architectures"] == list(CUBE_ARCHS)
    assert data["arch_attrs"]["sst"]["offset_s"] == 2e-9
    assert data["arch_attrs"]["sst"]["n_cycles"] == 100
    assert data["arch_attrs"]["first_photon"]["bin_s"] == 250e-12
    only = read_cube(path, ["sst"])
    assert list(only["histograms"]) == ["sst"]


def test_cube_interrupted_column_is_detected_and_rewritten(tmp_path, monkeypatch):
    path = tmp_path / "histograms.h5"
    cube = _create(path)
    cube.write_column(0, {a: _column(0, a) for a in CUBE_ARCHS})

    def killed() -> None:
        raise KeyboardInterrupt  # the process dies after the data, before the done flag

    monkeypatch.setattr(cube._file, "flush", killed)
    with pytest.raises(KeyboardInterrupt):
        cube.write_column(1, {a: _column(1, a) for a in CUBE_ARCHS})
    monkeypatch.undo()
    cube.close()

    with HistogramCube.open_existing(path) as cube:
        assert cube.done.tolist() == [True, False, False, False, False]
        assert cube.missing_columns()[0] == 1
        cube.write_column(1, {a: _column(1, a) for a in CUBE_ARCHS})
        assert cube.done[1]

    # a crashed writer that wrote data directly but never its flag
    with h5py.File(path, "r+") as f:
        f["histograms"]["sst"][2] = _column(2, "sst")
    with HistogramCube.open_or_create(
        path, CUBE_ARCHS, N_COLS, N_ROWS, N_BINS, np.uint32, _attrs()
    ) as cube:
        assert cube.missing_columns().tolist() == [2, 3, 4]


def test_cube_resume_refuses_another_run_and_bad_columns(tmp_path):
    path = tmp_path / "histograms.h5"
    _create(path).close()
    other = _attrs() | {"seed": 4}
    with pytest.raises(OutputError, match="seed"):
        HistogramCube.open_or_create(path, CUBE_ARCHS, N_COLS, N_ROWS, N_BINS, np.uint32, other)
    with pytest.raises(OutputError, match="shape"):
        HistogramCube.open_or_create(path, CUBE_ARCHS, N_COLS, N_ROWS, N_BINS + 1)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(OutputError, match="cannot open"):
        HistogramCube.open_existing(tmp_path / "junk.h5")
    with HistogramCube.open_existing(path) as cube:
        with pytest.raises(ValueError, match="outside"):
            cube.write_column(
                0, {"first_photon": np.full((N_ROWS, N_BINS), 2**32), "sst": _column(0, "sst")}
            )
        with pytest.raises(ValueError, match="gives"):
            cube.write_column(0, {"sst": _column(0, "sst")})
        with pytest.raises(IndexError):
            cube.write_column(N_COLS, {a: _column(0, a) for a in CUBE_ARCHS})
        assert not cube.done.any()
    with pytest.raises(OutputError):
        HistogramCube.create(tmp_path / "missing" / "h.h5", CUBE_ARCHS, 1, 1, 1)


def test_import_is_light():
    code = (
        "import sys, spadscan.outputs; "
        "print(','.join(m for m in ('OpenImageIO', 'trimesh', 'h5py', 'matplotlib') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


@pytest.mark.parametrize("durable", [True, False])
def test_atomic_path_replaces_only_on_success(tmp_path, durable: bool) -> None:
    from spadscan.outputs import atomic_path

    final = tmp_path / "f.bin"
    final.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_path(final, durable=durable) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("interrupted")
    assert final.read_bytes() == b"old"
    with atomic_path(final, durable=durable) as tmp:
        tmp.write_bytes(b"new")
    assert final.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]
