"""The numba options every kernel of the scan's packages compiles with (issue 15: the first run).

``KERNEL`` is passed as ``@njit(**KERNEL)`` by ``raycast``, ``optics``, ``detector``
and ``tdc``. One set of options for all of them, because:

- numba keys the implementations of numpy functions and builtins it compiles for
  a kernel (``np.empty``, ``np.zeros``, ``max``, ``searchsorted`` ...) on the
  calling kernel's compile flags (``numba.core.typing.templates``,
  ``_OverloadFunctionTemplate._get_impl``: the cache key holds the flags). Kernels
  that differed in ``nogil`` or ``error_model`` compiled ``np.empty(n, np.int64)``
  once per variant: 2.5 of the 32 CPU-s a cold column took in one process.
- ``error_model="numpy"``: a division by zero gives inf / nan (integers: 0) as in
  numpy instead of raising ``ZeroDivisionError``; every other result is the same
  bits. It drops the zero test and the exception path from every division, which
  is less code to type, lower and optimise.
- ``no_cfunc_wrapper=True``: no C-callable wrapper per compiled signature (used
  only when a kernel is passed as a first-class function value, which none is).
- ``nogil=True``: the kernels touch no Python object; threads may run them side
  by side.
- ``cache=True``: numba's on-disk cache (``spadscan.jit_cache``).

>>> sorted(KERNEL)
['cache', 'error_model', 'no_cfunc_wrapper', 'nogil']
"""

from __future__ import annotations

from typing import Any

__all__ = ["KERNEL"]

KERNEL: dict[str, Any] = {
    "cache": True,
    "nogil": True,
    "error_model": "numpy",
    "no_cfunc_wrapper": True,
}
