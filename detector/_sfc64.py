"""numpy's SFC64 generator and its uniform and exponential variates, inside numba (private).

The SPAD Monte-Carlo fills its blocks of random variates (``detector._streams``)
from ``numpy.random.Generator(numpy.random.SFC64(seed))`` objects. numpy makes
every value through a call of the bit generator's function pointer; here the
generator is inlined into the filling loop, which makes the *same* values, bit
for bit, at less than half the cost (``benchmarks/bench_detector.py``):

- SFC64 (C. Doty-Humphrey's Small Fast Chaotic generator, as numpy's
  ``numpy/random/src/sfc64/sfc64.h``): state ``(a, b, c, w)``,
  ``t = a + b + w; w += 1; a = b ^ (b >> 11); b = c + (c << 3);
  c = rotl(c, 24) + t``, output ``t``;
- a uniform double on [0, 1) is ``(t >> 11) * 2**-53`` (numpy's ``next_double``);
- a standard exponential is numpy's ziggurat (``random_standard_exponential``
  of ``distributions.c``: G. Marsaglia and W. W. Tsang, J. Stat. Softw. 5 (8),
  2000), with its 256-layer tables as numba's port of numpy's generator
  carries them (``numba.np.random._constants``, copied from numpy's
  ``ziggurat_constants.h``).

The state is a (4,) uint64 array ``(a, b, c, w)`` taken from a numpy
``SFC64`` (:func:`state_of`) and advanced in place, so a stream may go on in
numpy or here. ``tests/detector/test_sfc64.py`` holds the values to numpy's
own, including the ziggurat's rare branches.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.np.random._constants import fe_double, ke_double, we_double, ziggurat_exp_r

from spadbase.jit import KERNEL

__all__ = ["fill", "state_of"]

_KE = np.ascontiguousarray(ke_double, dtype=np.uint64)
_WE = np.ascontiguousarray(we_double, dtype=np.float64)
_FE = np.ascontiguousarray(fe_double, dtype=np.float64)
_R = float(ziggurat_exp_r)
_TO_DOUBLE = 1.0 / 9007199254740992.0  # 2**-53
_S11 = np.uint64(11)
_S3 = np.uint64(3)
_S8 = np.uint64(8)
_S24 = np.uint64(24)
_S40 = np.uint64(40)
_ONE = np.uint64(1)
_BYTE = np.uint64(0xFF)


def state_of(bit_generator: np.random.SFC64) -> np.ndarray:
    """The (4,) uint64 state ``(a, b, c, w)`` of a numpy SFC64 (a copy)."""
    st = bit_generator.state
    if st.get("has_uint32"):  # pragma: no cover - the streams never draw 32-bit values
        raise ValueError("an SFC64 with a buffered 32-bit half cannot be continued here")
    return np.array(st["state"]["state"], dtype=np.uint64)


@njit(**KERNEL)
def fill(state, uniforms, exponentials):  # pragma: no cover - numba
    """``uniforms`` with standard uniforms, then ``exponentials`` with standard exponentials.

    The values, in that order, of numpy's ``Generator.random(out=uniforms)``
    followed by ``Generator.standard_exponential(out=exponentials)`` on the
    SFC64 whose state is ``state`` (advanced in place). Either array may be empty.
    """
    a = state[0]
    b = state[1]
    c = state[2]
    w = state[3]
    for k in range(uniforms.shape[0]):
        t = a + b + w
        w += _ONE
        a = b ^ (b >> _S11)
        b = c + (c << _S3)
        c = ((c << _S24) | (c >> _S40)) + t
        uniforms[k] = np.float64(np.int64(t >> _S11)) * _TO_DOUBLE
    for k in range(exponentials.shape[0]):
        while True:
            t = a + b + w
            w += _ONE
            a = b ^ (b >> _S11)
            b = c + (c << _S3)
            c = ((c << _S24) | (c >> _S40)) + t
            ri = t >> _S3
            idx = ri & _BYTE
            ri >>= _S8
            x = np.float64(np.int64(ri)) * _WE[idx]
            if ri < _KE[idx]:  # 98.9 % of the draws
                break
            # the next uniform (numpy's next_double), for the base strip or the wedge
            t = a + b + w
            w += _ONE
            a = b ^ (b >> _S11)
            b = c + (c << _S3)
            c = ((c << _S24) | (c >> _S40)) + t
            u = np.float64(np.int64(t >> _S11)) * _TO_DOUBLE
            if idx == 0:
                x = _R - math.log1p(-u)
                break
            if (_FE[idx - _ONE] - _FE[idx]) * u + _FE[idx] < math.exp(-x):
                break
        exponentials[k] = x
    state[0] = a
    state[1] = b
    state[2] = c
    state[3] = w
