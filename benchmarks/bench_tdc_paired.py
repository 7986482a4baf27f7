"""In-frame CPU of this tree's TDC kernels against another checkout's, on the same inputs.

Runs the default frame (``spadscan scan``'s automotive preset, street, every
column) in one process with this tree's code; every call of
``tdc._kernels.group_edges``, ``multi_event_hist``, ``first_photon_hist`` and
``coincidence_hist`` is made twice, by this tree's kernel and by the other
checkout's (loaded from its ``tdc/_kernels.py``), on the same arguments (the
arrays they update in place copied for each), in alternating order (column
by column, so that neither always meets the caches the other warmed), and
their outputs must agree exactly. Prints each kernel's thread CPU
(``time.thread_time``) summed over the frame for both, and the ratio. Unlike
two separate frame runs, the pairing keeps the machine's load out of the
comparison.

The other checkout's file is imported from a copy in a temporary folder, under
a module name of its own: loaded from its own path by ``spec_from_file_location``,
numba wrote cache entries beside it, in the other checkout's ``__pycache__``,
whose environment names a module that does not exist there, and that
checkout's next ordinary run then failed loading them (``ModuleNotFoundError:
No module named '<dynamic>'``, session 23). The copy compiles afresh each run
(~10-20 s before the frame starts).

    python benchmarks/bench_tdc_paired.py --against /path/to/other/checkout
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import shutil
import sys
import tempfile
import time
from typing import Any

import numpy as np

# kernel -> indices of the arguments it updates in place (copied for each call)
_KERNELS = {
    "group_edges": (),
    "multi_event_hist": (10, 11),
    "first_photon_hist": (8,),
    "coincidence_hist": (11, 12),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="the other checkout (its tdc/_kernels.py)")
    args = ap.parse_args()
    path = os.path.join(args.against, "tdc", "_kernels.py")
    if not os.path.isfile(path):
        raise SystemExit(f"bench_tdc_paired: no {path}")
    with tempfile.TemporaryDirectory(prefix="bench_tdc_paired.") as tmp:
        # a copy under a name of its own: its numba cache stays in tmp (module notes)
        shutil.copyfile(path, os.path.join(tmp, "other_tdc_kernels.py"))
        sys.path.insert(0, tmp)
        try:
            other = importlib.import_module("other_tdc_kernels")
            _run(args, other)
        finally:
            sys.path.remove(tmp)


def _run(args: argparse.Namespace, other: Any) -> None:
    """The paired frame (module docstring), this tree's kernels against ``other``'s."""
    import tdc._kernels as mine
    from spadscan import scan as S
    from spadscan.config import load_config, resolve_config
    from spadscan.scenes import load_scene

    cpu = {k: [0, 0] for k in _KERNELS}  # ns: [this tree, the other]
    column = [0]

    def paired(name: str, fmine: Any, fother: Any, mutable: tuple[int, ...]) -> Any:
        n_other = len(inspect.signature(fother.py_func).parameters)

        def call(*a: Any) -> Any:
            res: list[Any] = [None, None]
            for who in (0, 1) if column[0] % 2 == 0 else (1, 0):
                b = list(a if who == 0 else a[:n_other])
                for i in mutable:
                    b[i] = b[i].copy()
                t = time.thread_time_ns()
                r = (fmine if who == 0 else fother)(*b)
                cpu[name][who] += time.thread_time_ns() - t
                res[who] = (r, [b[i] for i in mutable])
            (r0, m0), (r1, m1) = res
            for x, y in zip(r0 if isinstance(r0, tuple) else (r0,),
                            r1 if isinstance(r1, tuple) else (r1,), strict=True):  # fmt: skip
                if not np.array_equal(np.asarray(x), np.asarray(y)):
                    raise SystemExit(f"bench_tdc_paired: {name} differs from the other checkout's")
            for i, x in zip(mutable, m0, strict=True):
                a[i][...] = x  # this tree's in-place result, as the caller expects
            return r0

        return call

    for name, mutable in _KERNELS.items():
        setattr(mine, name, paired(name, getattr(mine, name), getattr(other, name), mutable))

    config = resolve_config(load_config("automotive", None, []))
    bundle = load_scene("street", threads=1)
    _ = bundle.scene.embree
    ctx = S.ScanContext.build(config, bundle)
    seeds = S.column_seeds(0, ctx.plan.n_cols)
    S.simulate_column(ctx, 0, seeds[0])  # kernels loaded (or compiled) in both trees
    for v in cpu.values():
        v[:] = [0, 0]
    load0 = os.getloadavg()[0]
    for j in range(ctx.plan.n_cols):
        column[0] = j
        S.simulate_column(ctx, j, seeds[j])
    doc: dict[str, Any] = {
        "against": os.path.abspath(args.against),
        "columns": ctx.plan.n_cols,
        "load_average": [load0, os.getloadavg()[0]],
        "thread_cpu_s": {
            k: {"this": v[0] / 1e9, "other": v[1] / 1e9, "ratio": v[0] / max(v[1], 1)}
            for k, v in cpu.items()
        },
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
