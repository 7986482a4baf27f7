"""``spadscan import tmf8820|tmf8829|tcspc-irf`` end to end on slices of the shared files.

Each import writes a measurement file that ``read_measurement`` accepts, with the runs,
shapes, bins and attributes docs/real_data.md describes; a broken input is refused with one
line naming it, exit code 2, and nothing written.
"""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from spadbase.constants import C_M_S
from spadscan.cli import main
from spadscan.config import load_config, resolve_config
from spadscan.importers.tcspc_irf import read_tcspc_irf
from spadscan.importers.tmf8820 import read_tmf8820
from spadscan.importers.tmf8829 import read_tmf8829
from spadscan.importers.to_measurement import TMF8820_ZONE_OF_MACRO, nearest_macro_pixel
from spadscan.measurement import read_measurement
from spadscan.scenes import load_scene

DATA = Path(__file__).resolve().parents[2] / "data" / "real"
TMF8820 = DATA / "tmf8820_lcspc"
TMF8829_LOG = DATA / "tmf8829" / "tmf8829_log_1770799073.json.gz"
WISC = DATA / "wisc_irf"
PRESET_CYCLES = resolve_config(load_config("tmf8820")).scan.cycles_per_position
N_CAPTURES = 4  # a slice of each captures file: the import is per capture
N_FRAMES = 2


def _slice_captures(src: Path, folder: Path) -> Path:
    out = folder / src.name
    out.write_text(json.dumps(json.loads(src.read_text())[:N_CAPTURES]))
    return out


@pytest.fixture(scope="module")
def log_slice(tmp_path_factory) -> Path:
    data = json.loads(gzip.decompress(TMF8829_LOG.read_bytes()))
    data["Result_Set"] = data["Result_Set"][:N_FRAMES]
    out = tmp_path_factory.mktemp("log") / "log.json.gz"
    out.write_bytes(gzip.compress(json.dumps(data).encode()))
    return out


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _refused(capsys, argv: list[str], *words: str) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("spadscan: error:"), err
    for w in words:
        assert w in err[0], err
    return err[0]


@pytest.mark.parametrize(
    ("captures", "stl"),
    [
        ("tall_block__tall_block.json", "tall_block__tall_block.stl"),
        ("pyramid__pyramid.json", "pyramid__pyramid2.stl"),
    ],
)
def test_tmf8820_captures_become_scene_runs(captures: str, stl: str, tmp_path: Path) -> None:
    src = _slice_captures(TMF8820 / captures, tmp_path)
    out = tmp_path / "out" / "scene.h5"
    out.parent.mkdir()
    assert main(["import", "tmf8820", str(src), "--mesh", str(TMF8820 / stl), "--out",
                 str(out), "-q"]) == 0  # fmt: skip
    assert _files(out.parent) == ["scene.h5", "scene.scene.toml"]
    m = read_measurement(out)
    raw = read_tmf8820(src)
    assert m.preset == "tmf8820" and len(m.runs) == N_CAPTURES
    assert [r.name for r in m.runs] == [f"capture_{i:03d}" for i in range(N_CAPTURES)]
    order = list(TMF8820_ZONE_OF_MACRO)
    assert sorted(order) == list(range(9)) and order[4] == 4  # a symmetry: the centre stays
    for r, cap in zip(m.runs, raw.captures, strict=True):
        assert r.architecture == "multi_event" and r.counts_kind == "counts"
        assert r.histogram.shape == (9, 128) and r.histogram.dtype == np.int64
        np.testing.assert_array_equal(r.histogram, cap.histograms[order])
        np.testing.assert_array_equal(r.reference_histogram, cap.reference_histogram)
        np.testing.assert_array_equal(r.pose, cap.pose_matrix)  # tall_block's row restored
        assert r.bin_s == pytest.approx(94.4e-12) and r.n_cycles == PRESET_CYCLES
        # time zero at the reference peak (sub-bin 14.30-14.35 in every file): the centre of
        # bin 14.3 is 14.8 bins after bin 0's left edge
        peak_from_t0 = -r.t0_s / r.bin_s - 0.5
        assert 14.2 < peak_from_t0 < 14.45 and peak_from_t0 == pytest.approx(
            r.attrs["reference_peak_bin"]
        )
        assert r.scene == "scene.scene.toml" and r.distance_m is None
        depths = r.attrs["sensor_depths_m"]
        assert depths.shape == (2, 9)
        np.testing.assert_allclose(depths, np.nan_to_num(cap.depths_m)[:, order])
        np.testing.assert_array_equal(r.attrs["sensor_zone_of_macro_pixel"], order)
        assert r.attrs["sensor_temperature_c"] == cap.temperature_c
        assert "not applied" in r.attrs["pose_source"]
    assert m.attrs["import_sources"].splitlines() == [captures, stl]
    # the scene the runs name loads as a scene: the STL by a relative path, one material
    bundle = load_scene(m.scene_path(m.runs[0]))
    assert bundle.scene.objects[0].material == "grey_target"
    assert m.instrument_config().receiver.sensor_rows == 12


def test_tmf8829_log_becomes_one_run_per_frame_and_zone_of_row_0(
    log_slice: Path, tmp_path: Path
) -> None:
    out = tmp_path / "log.h5"
    assert main(["import", "tmf8829", str(log_slice), "--out", str(out), "-q"]) == 0
    m = read_measurement(out)
    log = read_tmf8829(log_slice)
    assert m.preset == "tmf8829" and len(m.runs) == N_FRAMES * 16
    by_name = {r.name: r for r in m.runs}
    for f in log.frames:
        ref = f.reference_histograms.sum(axis=0)
        for c in range(16):
            r = by_name[f"frame_{f.frame_number:03d}_zone_r00_c{c:02d}"]
            # the 54 logged bins that hold whole TDC bins (218 raw bins >> 2), the 64 kept
            assert r.histogram.shape == (54,) and r.architecture == "multi_event"
            np.testing.assert_array_equal(r.histogram, f.zone_histograms[c, 0, :54])
            np.testing.assert_array_equal(r.attrs["logged_histogram"], f.zone_histograms[c, 0])
            np.testing.assert_array_equal(r.reference_histogram, ref[:54])
            np.testing.assert_array_equal(r.attrs["reference_histograms"], f.reference_histograms)
            assert r.bin_s == pytest.approx(816e-12) and r.n_cycles == 1_800_000
            # the reference peak (sub-bin 3.09 +- 0.04) at time zero
            assert 2.95 < -r.t0_s / r.bin_s - 0.5 < 3.25
            assert (r.attrs["zone_row"], r.attrs["zone_column"]) == (0, c)
            d = float(f.distances_m[0, c, 0])
            assert r.attrs["sensor_distance_m"] == d
            # the inferred key: a return of the histogram is where zone (0, c) reports one,
            # 2 d / c after the reference peak, within a quarter bin (the fit: 0.024 rms)
            h = r.histogram.astype(float) - np.median(r.histogram[40:54])
            ks = [k for k in range(4, 53) if h[k] >= max(h[k - 1], h[k + 1]) and h[k] > 50]
            peaks_s = []
            for k in ks:
                a, b, e = np.log(np.maximum(h[k - 1 : k + 2], 1.0))
                peaks_s.append(r.t0_s + (k + 0.5 + 0.5 * (a - e) / (a - 2 * b + e)) * r.bin_s)
            miss = np.min(np.abs(np.array(peaks_s) - 2 * d / C_M_S))
            assert miss < 0.25 * r.bin_s, (r.name, d, miss / r.bin_s)
            # the plane puts the macro-pixel's centre ray at the reported distance
            k_mp = r.attrs["macro_pixel"]
            x, y, z = r.attrs["sensor_xyz_m"]
            assert nearest_macro_pixel(m.instrument_config(), x / z, y / z)[0] == k_mp
            _, px, py = nearest_macro_pixel(m.instrument_config(), x / z, y / z)
            assert r.distance_m * np.sqrt(1 + px**2 + py**2) == pytest.approx(d, rel=1e-12)
            assert 0 <= k_mp < 256
    assert json.loads(m.attrs["device_configuration"])["nr_peaks"] == 1


def test_nearest_macro_pixel_is_the_lens_centre_rays() -> None:
    """The pinhole tangents of nearest_macro_pixel against the instrument's centre rays."""
    from spadscan.build import instrument_from_config
    from spadscan.config import load_config, resolve_config

    cfg = resolve_config(load_config("tmf8829"))
    _o, d = instrument_from_config(cfg).macro_centre_rays
    tan_abs = np.abs(d[:, :2] / d[:, 2:3])  # |tangents| about the +z axis (the preset's)
    for tx, ty in ((0.0, 0.0), (-0.625, -0.469), (0.31, 0.05), (-0.2, 0.6)):
        k, px, py = nearest_macro_pixel(cfg, tx, ty)
        # the returned tangents are macro-pixel k's own (columns along x, rows along y)
        np.testing.assert_allclose(tan_abs[k], [abs(px), abs(py)], atol=1e-12)
        # and no macro-pixel is nearer the direction's mirror image in the first quadrant
        dist = np.hypot(tan_abs[:, 0] - abs(tx), tan_abs[:, 1] - abs(ty))
        assert dist[k] == pytest.approx(dist.min(), abs=1e-12)


def test_tcspc_irfs_become_processed_runs(tmp_path: Path) -> None:
    files = sorted(WISC.glob("20190209_deer_high_mu__free__*.npy"))
    out = tmp_path / "irf.h5"
    assert main(["import", "tcspc-irf", *map(str, files), "--out", str(out), "-q"]) == 0
    m = read_measurement(out)
    assert m.preset == "tcspc" and [r.name + ".npy" for r in m.runs] == [f.name for f in files]
    for r, f in zip(m.runs, files, strict=True):
        irf = read_tcspc_irf(f)
        assert r.counts_kind == "processed" and r.histogram.dtype == np.float64
        assert r.bin_s == 8e-12 and r.architecture == "first_photon"
        pre = r.attrs["roll_bins"]
        np.testing.assert_array_equal(np.roll(r.histogram, -pre), irf.values)
        # the peak bin's centre is the target's return; the wrapped rising edge precedes it
        k = int(np.argmax(r.histogram))
        centre = (r.bin_edges_s[k] + r.bin_edges_s[k + 1]) / 2
        assert k == pre and centre == pytest.approx(2 * r.distance_m / 299_792_458.0, abs=1e-15)
        assert r.histogram[k - 3] < r.histogram[k - 1] < r.histogram[k]
        assert r.attrs["irf_kind"] in ("irf", "unimodal-irf")


def test_overrides_reach_the_instrument_and_the_runs(tmp_path: Path) -> None:
    f = sorted(WISC.glob("*.npy"))[0]
    out = tmp_path / "irf.h5"
    argv = ["import", "tcspc-irf", str(f), "--out", str(out), "-q",
            "--set", "scan.cycles_per_position=777", "--set", "spad.dcr_cps=50"]  # fmt: skip
    assert main(argv) == 0
    m = read_measurement(out)
    assert m.runs[0].n_cycles == 777 and m.instrument_config().spad.dcr_cps == 50
    assert m.config_toml.startswith('preset = "tcspc"')


def test_a_broken_input_is_refused_in_one_line_and_writes_nothing(
    tmp_path: Path, log_slice: Path, capsys
) -> None:
    stl = TMF8820 / "pyramid__pyramid2.stl"
    text = (TMF8820 / "pyramid__pyramid.json").read_text()
    cut = tmp_path / "cut.json"
    cut.write_text(text[: len(text) // 3])
    out = tmp_path / "o.h5"
    _refused(capsys, ["import", "tmf8820", str(cut), "--mesh", str(stl), "--out", str(out)],
             str(cut), "JSON")  # fmt: skip
    good = _slice_captures(TMF8820 / "pyramid__pyramid.json", tmp_path)
    bad_stl = tmp_path / "bad.stl"
    bad_stl.write_bytes(stl.read_bytes()[:100])
    _refused(capsys, ["import", "tmf8820", str(good), "--mesh", str(bad_stl), "--out",
                      str(out)], str(bad_stl))  # fmt: skip
    missing = tmp_path / "none.stl"
    _refused(capsys, ["import", "tmf8820", str(good), "--mesh", str(missing), "--out",
                      str(out)], str(missing))  # fmt: skip
    gz = tmp_path / "cut.json.gz"
    gz.write_bytes(log_slice.read_bytes()[:-200])
    _refused(capsys, ["import", "tmf8829", str(gz), "--out", str(out)], str(gz), "truncated")
    npy = tmp_path / "cut_tres-8ps_tlen-7504ps.npy"
    npy.write_bytes((WISC / "20190209_deer_high_mu__free__irf_tres-8ps_tlen-7504ps.npy")
                    .read_bytes()[:500])  # fmt: skip
    irf = WISC / "20190209_deer_high_mu__free__irf_tres-8ps_tlen-7504ps.npy"
    _refused(capsys, ["import", "tcspc-irf", str(irf), str(npy), "--out", str(out)], str(npy))
    _refused(capsys, ["import", "tcspc-irf", str(irf), str(irf), "--out", str(out)], "twice")
    _refused(capsys, ["import", "tcspc-irf", str(irf), "--out", str(out), "--set",
                      "spad.pdp=nan"], "spad.pdp")  # fmt: skip
    assert _files(tmp_path) == sorted(
        ["cut.json", "pyramid__pyramid.json", "bad.stl", "cut.json.gz", npy.name]
    )


def test_a_users_file_under_the_scene_name_is_kept(tmp_path: Path, capsys) -> None:
    src = _slice_captures(TMF8820 / "pyramid__pyramid.json", tmp_path)
    stl = tmp_path / "mesh.stl"
    shutil.copy(TMF8820 / "pyramid__pyramid2.stl", stl)
    mine = tmp_path / "o.scene.toml"
    mine.write_text("my notes\n")
    argv = ["import", "tmf8820", str(src), "--mesh", str(stl), "--out", str(tmp_path / "o.h5")]
    _refused(capsys, argv, str(mine), "not written by spadscan")
    assert mine.read_text() == "my notes\n" and not (tmp_path / "o.h5").exists()
    mine.unlink()
    assert main([*argv, "-q"]) == 0 and main([*argv, "-q"]) == 0  # its own file is replaced
    assert read_measurement(tmp_path / "o.h5").runs[0].scene == "o.scene.toml"
    assert 'mesh = "mesh.stl"' in mine.read_text()


def test_tmf8829_window_is_the_filled_bins_of_the_log(tmp_path: Path, capsys) -> None:
    """histogram_bins >> bin_shift (218 >> 2 = 54) is what the data fill: bins 55-63 are empty
    in every histogram of the log, bin 54 holds half a bin of background (2 of its 4 raw bins,
    to 5 Poisson sigma of the pooled counts); the preset's window is those 54 bins."""
    from spadscan.importers.to_measurement import tmf8829_filled_bins

    log = read_tmf8829(TMF8829_LOG)
    n = tmf8829_filled_bins(log.configuration)
    assert n == 54 == resolve_config(load_config("tmf8829")).tdc.n_bins
    h = log.zone_histograms[:, :, 0].astype(np.float64)  # the 16 distinct histograms a frame
    assert (log.zone_histograms[..., n + 1 :] == 0).all()
    assert (log.reference_histograms[..., n + 1 :] == 0).all()
    full = h[..., 45:n].sum() / (n - 45)  # flat background: the wall's returns end by bin 30
    half = h[..., n].sum()
    assert abs(half - 0.5 * full) < 5 * np.sqrt(0.5 * full), half / full
    # a log whose configuration cannot say it is refused in one line naming the file
    data = json.loads(gzip.decompress(TMF8829_LOG.read_bytes()))
    data["Result_Set"] = data["Result_Set"][:1]
    del data["configuration"]["bin_shift"]
    bad = tmp_path / "nobinshift.json.gz"
    bad.write_bytes(gzip.compress(json.dumps(data).encode()))
    _refused(capsys, ["import", "tmf8829", str(bad), "--out", str(tmp_path / "o.h5")],
             str(bad), "bin_shift")  # fmt: skip
