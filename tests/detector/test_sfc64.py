"""detector._sfc64: numpy's SFC64 uniforms and ziggurat exponentials, made in numba."""

from __future__ import annotations

import numpy as np
import pytest

from detector import _sfc64, _streams


@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_fill_gives_numpys_values_bit_for_bit(seed):
    bg = np.random.SFC64(seed)
    state = _sfc64.state_of(bg)
    gen = np.random.Generator(bg)
    # 4e6 exponentials: ~1 % take the ziggurat's slow branches (wedges and tail)
    for n_u, n_e in ((0, 0), (1, 0), (0, 1), (1000, 3), (7, 4_000_000)):
        u, e = np.empty(n_u), np.empty(n_e)
        _sfc64.fill(state, u, e)
        assert np.array_equal(u, gen.random(n_u))
        assert np.array_equal(e, gen.standard_exponential(n_e))
    # the state advanced exactly as numpy's
    assert np.array_equal(state, _sfc64.state_of(bg))


def test_fill_reaches_the_base_strip_and_the_wedges():
    # values beyond r = 7.697 come only from the tail branch (idx 0): exp(-r) = 1 draw in 2200
    state = _sfc64.state_of(np.random.SFC64(7))
    e = np.empty(4_000_000)
    _sfc64.fill(state, np.empty(0), e)
    assert (e > 7.6971174701310497).sum() > 0
    # and the values are standard exponentials: mean 1 within 5 sigma (sigma = 1 / sqrt(n))
    assert abs(e.mean() - 1.0) < 5.0 / np.sqrt(e.size)


def test_child_state_continues_the_child_generator_stream():
    rng = np.random.default_rng(3)
    gens = _streams.ChildGenerators(rng, 3)
    ref = _streams.ChildGenerators(np.random.default_rng(3), 3)
    for i in (2, 0, 1):
        u, e = np.empty(100), np.empty(50)
        _sfc64.fill(gens.state(i), u, e)
        assert np.array_equal(u, ref[i].random(100))
        assert np.array_equal(e, ref[i].standard_exponential(50))
    assert np.shares_memory(gens.state(1), gens.state(1))
    # 128 bytes apart: two threads never write one cache line
    assert gens.state(1).ctypes.data - gens.state(0).ctypes.data == 128
