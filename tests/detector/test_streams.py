"""Variate streams and the helper thread: the events do not depend on who makes the blocks.

- One thread or two (``threads=1``: everything on the calling thread;
  ``threads=2``: a helper thread makes blocks ahead, in an order that varies
  from run to run) give bit-identical events for every dead-time model, whole
  or streamed.
- The child generators are the ``SeedSequence`` children of a fixed draw from
  the caller's generator, whichever thread makes them and whatever spacers
  the false-sharing guard leaves behind.
- A producer's blocks depend on the block index only, not on the thread or
  the order in which they are made.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable

import numpy as np
import pytest

from detector import (
    Events,
    SpadParams,
    _streams,
    constant_flux,
    iter_events,
    simulate,
    simulate_into,
)
from optics.flux import PhotonFlux
from raycast.sensor import SensorLayout
from spadbase.errors import ParameterError

LAYOUT = SensorLayout(n_rows=12, n_cols=4, pitch_m=15e-6)
PERIOD = 200e-9
FULL = SpadParams(
    pdp=0.4, fill_factor=0.8, pitch_m=15e-6, dead_time_s=10e-9, dead_time_model="passive",
    pulse_width_s=0.0, dcr_cps=2e5, afterpulse_prob=0.05, afterpulse_tau_s=(5e-9, 40e-9),
    afterpulse_weights=(0.6, 0.4), crosstalk_h=0.04, crosstalk_v=0.02, crosstalk_d=0.01,
    jitter_fwhm_s=150e-12, crosstalk_delay_s=0.0, jitter_tail_fraction=0.1,
    jitter_tail_tau_s=300e-12,
)  # fmt: skip


def _flux() -> PhotonFlux:
    """Background on every SPAD and a pulsed return, so that every stream is read."""
    n_t, dt = 80, 0.5e-9
    t = (np.arange(n_t) + 0.5) * dt
    shape = np.exp(-0.5 * ((t - 20e-9) / 2e-9) ** 2)
    sig = np.outer(np.linspace(0.5, 2.0, LAYOUT.n_spad), shape * 3.0 / (shape.sum() * dt))
    bg = np.linspace(2e7, 6e7, LAYOUT.n_spad)
    return PhotonFlux(layout=LAYOUT, t0_s=0.0, dt_s=dt, signal_rate_cps=sig,
                      background_rate_cps=bg, period_s=PERIOD)  # fmt: skip


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed))


@pytest.mark.parametrize("model", ["nonparalyzable", "paralyzable", "passive"])
def test_one_and_two_threads_give_bit_identical_events(model):
    spad = dataclasses.replace(FULL, dead_time_model=model)
    flux = _flux()
    n = 600  # some 60 000 arrivals: many blocks of every stream
    one = simulate(flux, spad, n_cycles=n, rng=_rng(5), threads=1)
    assert len(one) > 20_000 and np.all(np.diff(one.data["cycle"]) >= 0)
    for _ in range(3):  # the helper's share and order of the blocks vary
        two = simulate(flux, spad, n_cycles=n, rng=_rng(5), threads=2)
        assert np.array_equal(two.data, one.data)
    assert np.array_equal(simulate(flux, spad, n_cycles=n, rng=_rng(5)).data, one.data)
    parts = list(iter_events(flux, spad, n_cycles=n, rng=_rng(5), chunk_cycles=37, threads=2))
    assert np.array_equal(Events.concatenate(parts).data, one.data)
    got: list[Events] = []
    stats = simulate_into(flux, spad, got.append, n_cycles=n, rng=_rng(5), chunk_cycles=100,
                          threads=1)  # fmt: skip
    assert np.array_equal(Events.concatenate(got).data, one.data)
    assert stats.n_events == len(one)


def test_caller_generator_advances_by_a_fixed_amount():
    flux, spad = _flux(), FULL
    a, b = _rng(9), _rng(9)
    simulate(flux, spad, n_cycles=5, rng=a, threads=2)
    simulate(flux, spad, n_cycles=300, rng=b, threads=1)
    assert a.bit_generator.state == b.bit_generator.state


def _sfc64_seeded(words: np.ndarray) -> np.random.Generator:
    """numpy's SFC64 seeding, written out: state (w0, w1, w2, 1), then 12 steps."""
    bg = np.random.SFC64(0)
    state = np.array([words[0], words[1], words[2], 1], dtype=np.uint64)
    bg.state = {"bit_generator": "SFC64", "state": {"state": state}, "has_uint32": 0,
                "uinteger": 0}  # fmt: skip
    bg.random_raw(12)
    return np.random.Generator(bg)


def test_child_generators_are_seeded_by_one_seed_sequence():
    rng = _rng(3)
    gens = _streams.ChildGenerators(rng, 3)
    entropy = _rng(3).bit_generator.random_raw(4).view(np.uint32)
    words = np.random.SeedSequence(entropy).generate_state(12, np.uint64)
    made = {}

    def take(i: int) -> None:
        made[i] = gens[i].random(64)

    threads = [threading.Thread(target=take, args=(i,)) for i in (2, 0)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    take(1)
    for i in range(3):
        ref = _sfc64_seeded(words[4 * i : 4 * i + 4])
        assert np.array_equal(made[i], ref.random(64)), i
    assert gens[0] is gens[0]
    assert rng.bit_generator.state == _advanced(_rng(3), 4).bit_generator.state


def _advanced(rng: np.random.Generator, n: int) -> np.random.Generator:
    rng.bit_generator.random_raw(n)
    return rng


def test_producer_blocks_depend_on_the_index_only():
    def run(order: str) -> list[np.ndarray]:
        gens = _streams.ChildGenerators(_rng(4), 2)
        stream = _streams.Stream("x", 2, lambda k, g: gens[g].random(10 + k), lead=3)
        prod = _streams.Producer([stream])
        if order == "helper":
            _streams.attach(prod)
        out = [prod.take(stream) for _ in range(9)]
        prod.close()
        return out

    alone, helped = run("alone"), run("helper")
    assert all(np.array_equal(a, b) for a, b in zip(alone, helped, strict=True))
    assert [a.shape[0] for a in alone] == [10 + k for k in range(9)]


def test_maker_errors_reach_the_consumer():
    def make(k: int, g: int) -> np.ndarray:
        if k == 2:
            raise RuntimeError("block 2")
        return np.zeros(1)

    stream = _streams.Stream("x", 1, make, lead=2)
    prod = _streams.Producer([stream])
    _streams.attach(prod)
    prod.take(stream)
    prod.take(stream)
    with pytest.raises(RuntimeError, match="block 2"):
        prod.take(stream)
    prod.close()


def _ctrl_c() -> None:
    raise KeyboardInterrupt


def _ctrl_c_numba_wrapped() -> None:
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as ki:
        raise SystemError("CPUDispatcher(...) returned a result with an exception set") from ki


@pytest.mark.parametrize(
    ("interrupt", "kind"), [(_ctrl_c, KeyboardInterrupt), (_ctrl_c_numba_wrapped, SystemError)]
)
def test_ctrl_c_while_making_a_block_ahead_is_raised_at_once(
    interrupt: Callable[[], None], kind: type[BaseException]
) -> None:
    """A Ctrl-C lands in the main thread, also while it makes another stream's block
    ahead of its consumer; handed over only, it was lost whenever that block was never
    taken (a run ended rc 0 after a Ctrl-C). Other errors still wait for the consumer."""

    def make(k: int, g: int) -> np.ndarray:
        if k == 1:
            interrupt()
        if k == 2:
            raise RuntimeError("block 2")
        return np.zeros(1)

    stream = _streams.Stream("x", 1, make, lead=3)
    prod = _streams.Producer([stream])
    prod.take(stream)
    ahead = prod.pick()
    assert ahead is not None and ahead[1] == 1
    with pytest.raises(kind):
        prod.make(ahead)
    ahead = prod.pick()
    assert ahead is not None and ahead[1] == 2
    prod.make(ahead)  # handed over: the consumer meets it when it gets there
    with pytest.raises(kind):
        prod.take(stream)
    with pytest.raises(RuntimeError, match="block 2"):
        prod.take(stream)
    prod.close()


def test_threads_must_be_positive():
    with pytest.raises(ParameterError, match="threads"):
        simulate(constant_flux(LAYOUT, 1e6, PERIOD), FULL, n_cycles=1, rng=_rng(0), threads=0)
