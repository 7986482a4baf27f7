"""The one chain (``spadscan.chain``): photons -> avalanches -> every TDC -> depth.

``spadscan histogram``, ``spadscan scan`` and ``spadscan lab`` run it, shown by
behaviour: with the same seeds, each gives the histograms and depths that
``run_chain`` gives on the same flux. The measurements of one stream equal each
measurement's rows alone; the stage timer charges nested stages once and names
the innermost stage of a failure.
"""

from __future__ import annotations

import time
import types

import numpy as np
import pytest

from spadscan.chain import (
    ChainParams,
    StageTimer,
    flux_from_response,
    run_chain,
    split_at_measurements,
)
from spadscan.config import load_config, resolve_config
from spadscan.histogram import STAGES, run_histogram, trace_plane_response

LAB = ["numerics.rays=20000"]


def _lab(*sets: str):  # noqa: D103
    return resolve_config(load_config("lab", None, [*LAB, *sets]))


@pytest.fixture(scope="module")
def lab_flux():
    """The lab preset's white target at 3 m (1.96 W/m^2 ambient), traced once."""
    cfg = _lab("ambient.irradiance_w_m2=1.96")
    response = trace_plane_response(cfg, rng=np.random.default_rng(11))
    return cfg, response, flux_from_response(response, cfg)


def _assert_same(a, b) -> None:
    """Two one-measurement chain results (or a result and a run_histogram) are bit-identical."""
    assert a.histograms.keys() == b.histograms.keys()
    for name in a.histograms:
        np.testing.assert_array_equal(a.histograms[name].counts, b.histograms[name].counts)
        for key in ("range_m", "intensity", "valid", "snr"):
            np.testing.assert_array_equal(
                getattr(a.depth[name], key), getattr(b.depth[name], key), err_msg=key
            )
    assert a.counts_by_cause == b.counts_by_cause


# ----------------------------------------------------------------------------- consumers
def test_run_histogram_is_the_chain_on_its_flux(lab_flux) -> None:
    cfg, response, flux = lab_flux
    seed, n = 4, 3000
    hist = run_histogram(cfg, n_cycles=n, seed=seed, response=response)
    detector_ss = np.random.SeedSequence(seed).spawn(len(STAGES))[1]
    chain = run_chain(flux, cfg, None, n, np.random.default_rng(detector_ss))
    assert chain.counts_by_cause["background"] > 0 and chain.counts_by_cause["signal"] > 0
    _assert_same(hist, chain)
    assert hist.stats == chain.stats


def test_a_lab_point_is_the_chain_cut_into_measurements(lab_flux) -> None:
    from spadscan.lab import LabPoint, point_config, point_seed_sequence, simulate_point

    base, _r, _f = lab_flux
    point = LabPoint("black", 0.1, 2.0)
    m, c = 6, 700
    result = simulate_point(base, point, n_measurements=m, n_cycles=c, seed=3)
    cfg = point_config(base, point)
    trace_ss, detector_ss = point_seed_sequence(3, point).spawn(len(STAGES))
    response = trace_plane_response(cfg, rng=np.random.default_rng(trace_ss))
    chain = run_chain(
        flux_from_response(response, cfg),
        cfg,
        None,
        m * c,
        np.random.default_rng(detector_ss),
        measurement_cycles=c,
    )
    assert len(chain.measurements) == m and result.avalanches == chain.avalanches
    k = result.macro_pixel
    for j, meas in enumerate(chain.measurements):
        assert meas.index == j
        for a, name in enumerate(chain.architectures):
            assert result.valid[j, a] == meas.depth[name].valid[k]
            np.testing.assert_array_equal(result.range_m[j, a], meas.depth[name].range_m[k])
    assert np.isfinite(result.range_m).any()


@pytest.mark.parametrize("line_background", ["adaptive", "ratio", "coverage"])
def test_a_scan_column_is_the_chain_on_its_flux(line_background: str) -> None:
    from raycast.brdf import lambertian
    from raycast.estimator import trace_position
    from raycast.geometry import Pose
    from raycast.scene import Scene
    from raycast.targets import plane_target
    from spadscan.scan import ScanContext, children, simulate_column

    cfg = resolve_config(
        load_config(
            "automotive",
            None,
            [
                "scan.fov_x_deg=1.0",
                "numerics.rays=2000",
                "scan.cycles_per_position=40",
                f"numerics.line_background={line_background}",
            ],
        )
    )
    plane = plane_target(
        8.0, lambertian(0.5), origin=np.zeros(3), direction=np.array([0.0, 0.0, 1.0]), size_m=50.0
    )
    bundle = types.SimpleNamespace(scene=Scene((plane,), threads=1), name="plane")
    ctx = ScanContext.build(cfg, bundle, keep_histograms=True)
    ss = np.random.SeedSequence(9)
    column = simulate_column(ctx, 1, ss)

    trace_ss, detector_ss = children(ss, len(STAGES))
    response = trace_position(
        bundle.scene,
        ctx.instrument,
        rays=ctx.config.numerics.rays,
        rng=np.random.default_rng(trace_ss),
        max_bounces=ctx.config.numerics.max_specular_bounces,
        forward_rays=0,
        illumination=ctx.line_beam,
        pose=Pose.azimuth_elevation(float(ctx.plan.azimuth_rad[1])),
        background=line_background,  # a line column's per-SPAD background (docs/scan.md)
        background_levels=ctx.config.numerics.background_levels,
    )
    chain = run_chain(
        flux_from_response(response, ctx.config),
        ctx.config,
        ctx.architectures,
        ctx.plan.cycles,
        np.random.default_rng(detector_ss),
    )
    rows = ctx._row_order
    assert column.avalanches == chain.avalanches > 0
    for name in ctx.architectures:
        np.testing.assert_array_equal(column.histograms[name], chain.histograms[name].counts[rows])
        np.testing.assert_array_equal(column.valid[name], chain.depth[name].valid[rows])
        np.testing.assert_array_equal(column.snr[name], chain.depth[name].snr[rows])
    assert set(column.elapsed_s) == {"raycast", "optics", "detector_tdc", "depth"}


# ----------------------------------------------------------------------------- the chain itself
def test_measurements_of_one_stream_equal_each_measurement_alone(lab_flux) -> None:
    """Chunks of 700 cycles straddle the 1000-cycle measurements; each measurement's
    histograms equal ``tdc.run_architectures`` on its rows of the whole stream alone.

    Counts are equal; a single count moved between bins would shift a range by
    ~1e-4 m, and the tolerance 1e-9 m only allows the rounding of the SST offset
    (the mean pulse width, summed chunk by chunk).
    """
    import detector
    import tdc

    cfg, response, flux = lab_flux
    m, c = 4, 1000
    chain = run_chain(
        flux,
        cfg,
        None,
        m * c,
        np.random.default_rng(5),
        measurement_cycles=c,
        chunk_cycles=700,
        keep_events=True,
    )
    whole = detector.simulate(flux, cfg.spad, n_cycles=m * c, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(chain.events.data, whole.data)
    depth = ChainParams.from_config(cfg).depth
    for j, meas in enumerate(chain.measurements):
        rows = whole.data[(whole.data["cycle"] >= j * c) & (whole.data["cycle"] < (j + 1) * c)]
        alone = detector.Events(rows, c, whole.period_s, whole.layout, first_cycle=j * c)
        hists = tdc.run_architectures(alone, cfg.tdc)
        for name in tdc.ARCHITECTURES:
            np.testing.assert_array_equal(meas.histograms[name].counts, hists[name].counts)
            est = tdc.estimate_depth(hists[name], depth)
            np.testing.assert_allclose(meas.depth[name].range_m, est.range_m, atol=1e-9)
            np.testing.assert_array_equal(meas.depth[name].valid, est.valid)
    with pytest.raises(ValueError, match="measurements"):
        _ = chain.histograms  # four measurements: no single set of histograms


def test_chain_params_stand_for_a_config(lab_flux) -> None:
    """A sweep passes SPAD settings without a config: the same numbers as a config with them."""
    cfg, _response, flux = lab_flux
    other = _lab("ambient.irradiance_w_m2=1.96", "spad.dead_time_model=nonparalyzable")
    params = ChainParams(spad=other.spad, tdc=cfg.tdc, depth=ChainParams.from_config(cfg).depth)
    by_params = run_chain(flux, params, ["sst"], 500, np.random.default_rng(2))
    by_config = run_chain(flux, other, ["sst"], 500, np.random.default_rng(2))
    passive = run_chain(flux, cfg, ["sst"], 500, np.random.default_rng(2))
    _assert_same(by_params, by_config)
    assert by_params.architectures == ("sst",)
    assert by_params.avalanches != passive.avalanches  # the dead-time model was honoured


def test_measurement_cycles_must_divide_the_run(lab_flux) -> None:
    cfg, _response, flux = lab_flux
    with pytest.raises(ValueError, match="does not divide"):
        run_chain(flux, cfg, None, 1000, np.random.default_rng(0), measurement_cycles=300)


def test_split_at_measurements_cuts_at_the_borders() -> None:
    from detector import Events
    from detector.events import EVENT_DTYPE
    from raycast.sensor import SensorLayout

    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=15e-6)
    cycles = np.array([7, 7, 9, 10, 10, 14, 19, 20, 23])
    data = np.zeros(cycles.size, EVENT_DTYPE)
    data["cycle"] = cycles
    chunk = Events(data, 17, 1e-7, layout, first_cycle=7)  # cycles 7 .. 23
    parts = list(split_at_measurements(chunk, 10))
    assert [(m, p.first_cycle, p.n_cycles) for m, p in parts] == [
        (0, 7, 3),
        (1, 10, 10),
        (2, 20, 4),
    ]
    assert [p.data["cycle"].tolist() for _, p in parts] == [[7, 7, 9], [10, 10, 14, 19], [20, 23]]
    inside = Events(data[3:6], 10, 1e-7, layout, first_cycle=10)  # cycles 10 .. 19
    assert list(split_at_measurements(inside, 10)) == [(1, inside)]


# ----------------------------------------------------------------------------- the stage timer
def test_stage_timer_charges_a_nested_stage_to_itself_only() -> None:
    timer = StageTimer()
    with timer.stage("detector", key="detector_tdc"):
        with timer.stage("depth"):
            time.sleep(0.05)
    with timer.stage("tdc", key="detector_tdc"):
        pass
    assert timer.elapsed_s["depth"] >= 0.05
    assert timer.elapsed_s["detector_tdc"] < 0.04


def test_stage_timer_names_the_innermost_stage_of_a_failure() -> None:
    timer = StageTimer()
    with pytest.raises(ZeroDivisionError) as info:
        with timer.stage("detector", "passive"):
            with timer.stage("depth", "cmm"):
                _ = 1 / 0
    assert info.value.__notes__ == ["stage depth, model cmm"]
    assert set(timer.elapsed_s) == {"detector", "depth"}
