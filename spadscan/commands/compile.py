"""Compile the numba kernels of ``spadscan scan`` and ``spadscan spad`` ahead of their first run.

Run once after installing (the README's install line does): a first
``spadscan scan`` then starts at once instead of compiling for about half a
minute. The kernels are compiled by running the commands' own code on a small
input, one column of the preset's scan (and a 4 x 4 SPAD bench, laser off), so
that each kernel is compiled for exactly the argument types the commands call
it with; as in a scan's first run (:mod:`spadscan.jit_cache`), the SPAD and
TDC kernels compile in two helper processes beside the tracer and the optics.
The machine code goes into numba's on-disk cache (``__pycache__`` beside each
module, or ``NUMBA_CACHE_DIR``). numba keys it on each source file's contents,
the numba version and this CPU, so it stays valid until one of those changes;
a kernel whose file was edited is compiled again by its next run (and by this
command); with everything compiled it checks in a few seconds. ``--preset`` /
``--config`` / ``--set`` choose the configuration whose scan is run (one that
cannot scan is refused as ``spadscan scan`` refuses it); the kernels' types do
not depend on its values, so one run serves every preset that scans. The
ray kernels of ``spadscan power-ratio`` are among the scan's.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

from spadscan.commands._common import config_from_args

if TYPE_CHECKING:
    from spadscan.config import Config

HELP = "compile the numba kernels of scan and spad ahead of their first run (after installing)"
DEFAULT_PRESET = "automotive"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing")


def _where() -> str:
    from numba.core import config as numba_config

    return numba_config.CACHE_DIR or "__pycache__ beside each module"


def _cpu_s() -> float:
    """CPU time of this process and of its finished children (the helpers) [s]."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _spad_bench(config: Config) -> None:
    """What ``spadscan spad`` runs, on its default 4 x 4 array for a few cycles."""
    import numpy as np

    from detector import constant_flux, simulate_into
    from raycast.sensor import SensorLayout

    spad = config.spad
    macro = math.gcd(4, 4, config.receiver.macro_size)
    layout = SensorLayout(n_rows=4, n_cols=4, pitch_m=spad.pitch_m, macro_size=macro)
    period_s = 1.0 / config.laser.rep_rate_hz
    flux = constant_flux(layout, 1e6, period_s)
    simulate_into(flux, spad, lambda _ev: None, n_cycles=4, rng=np.random.default_rng(0))


def run(args: argparse.Namespace) -> int:
    from spadscan.jit_cache import SCAN_KERNELS, SPAD_KERNELS, cold_kernels, compile_estimate_s

    config = config_from_args(args)
    kernels = tuple(dict.fromkeys((*SCAN_KERNELS, *SPAD_KERNELS)))
    # cold: no entry at all for the current source; a kernel cached for other argument
    # types only reads as warm, so the small runs below go ahead in any case (~2 s warm)
    cold = cold_kernels(kernels)
    if not args.quiet:
        print(
            f"spadscan: compiling {len(cold)} of the {len(kernels)} numba kernels of scan and "
            f"spad (once; about {compile_estimate_s(cold) / 2:.0f} s on 2 cores)..."
            if cold
            else f"spadscan: checking the {len(kernels)} compiled kernels of scan and spad...",
            flush=True,
        )
    t0, c0 = time.perf_counter(), _cpu_s()
    with _counting_compilations() as compiled:
        _small_runs(config, "lab" if args.preset == "lab" else "street")  # as scan picks
    left = cold_kernels(kernels)
    if not args.quiet:
        print(
            f"spadscan: done in {time.perf_counter() - t0:.1f} s ({_cpu_s() - c0:.1f} CPU-s; "
            f"{compiled[0]} kernels compiled in this process"
            + (", the SPAD and TDC kernels in two helpers" if cold else "")
            + f"); numba cache: {_where()}"
            + (f"; still cold: {', '.join(left)}" if left else "")
        )
    return 0


def _small_runs(config: Config, scene: str) -> None:
    """The scan's and the bench's code on small inputs: every kernel they call, compiled."""
    from spadscan.pipeline import run_scan

    # one column of the preset's scan (one position of a raster), at most 100 cycles, no
    # files: on a cold cache run_scan compiles in this process and in two helper processes
    # beside it (the SPAD and TDC kernels); the kernels' argument types do not depend on
    # the sizes, so they are the full scan's
    scan = config.scan
    small = {"fov_x_deg": scan.res_x_deg, "cycles_per_position": min(scan.cycles_per_position, 100)}
    if scan.pattern == "raster":
        small["fov_y_deg"] = scan.res_y_deg
    run_scan(config.replace("scan", **small), scene, workers=1, progress=False)
    _spad_bench(config)


@contextlib.contextmanager
def _counting_compilations() -> Iterator[list[int]]:
    """A counter of the kernels numba compiles (not loads) in this process meanwhile.

    Kernels called from Python only: the helpers a kernel calls (and numba's own
    implementations of numpy functions) compile inside it and are not counted.
    """
    import numba.core.event as ev

    count, depth = [0], [0]

    class _Counter(ev.Listener):
        def on_start(self, event: ev.Event) -> None:
            depth[0] += 1

        def on_end(self, event: ev.Event) -> None:
            depth[0] -= 1
            if depth[0] == 0:
                count[0] += 1

    with ev.install_listener("numba:compile", _Counter()):
        yield count
