"""spadscan.jit_cache: the kernels a command names exist, and an empty cache reads as cold."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys

from spadscan.jit_cache import RAY_KERNELS, SCAN_KERNELS, SPAD_KERNELS


def test_every_named_kernel_is_a_cached_dispatcher():
    for qualified in {*SCAN_KERNELS, *SPAD_KERNELS, *RAY_KERNELS}:
        module, _, name = qualified.rpartition(".")
        d = getattr(importlib.import_module(module), name)
        assert hasattr(d, "py_func") and d._cache is not None, qualified


def test_an_empty_cache_is_cold_and_announced(tmp_path):
    code = (
        "import io, json\n"
        "from spadscan.jit_cache import SCAN_KERNELS, cold_kernels, note_compiling\n"
        "s = io.StringIO()\n"
        "print(json.dumps([cold_kernels(SCAN_KERNELS), note_compiling(SCAN_KERNELS, s), "
        "s.getvalue()]))\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    cold, said, line = json.loads(out.stdout)
    assert set(cold) == set(SCAN_KERNELS) and said
    assert line.startswith("spadscan: compiling numba kernels (first run only, ~")


def test_the_tdc_helper_runs_every_architecture():
    """The helper a cold scan forks: every architecture and the depth on synthetic avalanches."""
    from raycast.sensor import SensorLayout
    from spadscan.chain import ChainParams
    from spadscan.config import load_config, resolve_config
    from spadscan.jit_cache import compile_tdc_ahead

    config = resolve_config(load_config("automotive"))
    rx = config.receiver
    layout = SensorLayout(
        n_rows=rx.sensor_rows, n_cols=4, pitch_m=config.spad.pitch_m, macro_size=rx.macro_size
    )
    names = ("first_photon", "coincidence", "multi_event", "sst")
    proc = compile_tdc_ahead(
        ChainParams.from_config(config), names, layout, 1.0 / config.laser.rep_rate_hz
    )
    assert proc is not None
    proc.join(300)
    assert proc.exitcode == 0


def test_the_detector_helper_compiles_what_a_column_calls():
    """The helper's synthetic flux gives every SPAD kernel the argument types of a real
    line-scan column: after both, each kernel holds one signature (a second one would
    be a compilation the first column does again beside the helper)."""
    import textwrap

    script = textwrap.dedent(
        """
        import json
        import spadscan.workers as w
        w.worker_init = lambda pid: None  # in-process: no parent to follow
        from spadscan import jit_cache
        from spadscan.config import load_config, resolve_config
        from spadscan.scan import ScanContext, column_seeds, simulate_column
        from spadscan.scenes import load_scene
        import detector._kernels as K
        config = resolve_config(load_config("automotive", None, ["scan.fov_x_deg=1"]))
        ctx = ScanContext.build(config, load_scene("street", threads=1))
        jit_cache._compile_detector(0, ctx.chain_params.spad, ctx.instrument.layout,
                                    1.0 / config.laser.rep_rate_hz)
        names = ("_fill_source_table", "fold_signal", "background_batch", "jitter_block", "advance")
        from detector import _sfc64
        kernels = {n: getattr(K, n) for n in names} | {"fill": _sfc64.fill}
        assert all(len(k.signatures) == 1 for k in kernels.values()), "helper missed one"
        simulate_column(ctx, 0, column_seeds(0, ctx.plan.n_cols)[0])
        print(json.dumps({n: len(k.signatures) for n, k in kernels.items()}))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=600
    )
    counts = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(counts) == 6 and counts == dict.fromkeys(counts, 1)


_WATCHED = """
import json, os, sys
import numpy as np
sys.path.insert(0, {folder!r})
import kern
from spadscan.jit_cache import CompileWatch, cold_kernels
look_ahead = cold_kernels(["kern.f"])
with CompileWatch(sys.stderr) as w:  # a stream the forked child shares
    for x in {args}:
        kern.f(x)
    if {fork}:
        pid = os.fork()
        if pid == 0:  # a forked worker compiles a new signature: counted, said once
            kern.f(np.complex128(1.0))
            os._exit(0)
        os.waitpid(pid, 0)
print(json.dumps([look_ahead, w.compiled]))
"""


def _watched(tmp_path, args: str, fork: bool = False) -> tuple[list[str], int, str]:
    """A cached kernel in its own module, called with ``args`` under a CompileWatch."""
    (tmp_path / "kern.py").write_text(
        "from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n"
    )
    code = _WATCHED.format(folder=str(tmp_path), args=args, fork=fork)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    look_ahead, compiled = json.loads(out.stdout.strip().splitlines()[-1])
    return look_ahead, compiled, out.stderr


def test_a_new_signature_of_a_cached_kernel_is_counted_and_announced(tmp_path):
    """The look ahead takes a kernel cached for other types for warm; the watch sees numba
    compile it (and a load from the cache is no compilation)."""
    look_ahead, compiled, said = _watched(tmp_path, "[1, 2.0]")
    assert look_ahead == ["kern.f"] and compiled == 2  # int64 and float64, both compiled
    assert said.count("spadscan: compiling numba kernels") == 1
    look_ahead, compiled, said = _watched(tmp_path, "[3, 4.0]")
    assert look_ahead == [] and compiled == 0 and said == ""  # both loaded from the cache
    look_ahead, compiled, said = _watched(tmp_path, "[5, np.float32(6.0)]")
    assert look_ahead == [] and compiled == 1  # the look ahead said warm: float32 is new
    assert said.count("spadscan: compiling numba kernels") == 1


def test_a_forked_worker_compiling_is_counted_in_the_parent(tmp_path):
    _watched(tmp_path, "[1]")  # int64 cached
    look_ahead, compiled, said = _watched(tmp_path, "[1]", fork=True)
    assert look_ahead == [] and compiled == 1  # the child's complex128
    assert said.count("spadscan: compiling numba kernels") == 1


# the modules of the scan's kernels (SCAN_KERNELS), read as source
_SCAN_KERNEL_FILES = sorted({k.rpartition(".")[0] for k in SCAN_KERNELS})


def _njit_functions(tree) -> dict[str, bool]:
    """Module-level numba functions: name -> whether it is inlined or typed (eager)."""
    import ast

    out = {}
    for node in tree.body:
        if not isinstance(node, ast.FunctionDef):
            continue
        for d in node.decorator_list:
            call = d if isinstance(d, ast.Call) else None
            fn = call.func if call is not None else d
            if getattr(fn, "id", getattr(fn, "attr", "")) in ("njit", "jit"):
                keywords = call.keywords if call is not None else []
                out[node.name] = any(k.arg == "inline" for k in keywords) or bool(
                    call is not None and call.args
                )
    return out


def _compile_habits(source: str) -> list[str]:
    """What makes a cold scan compile more than it needs to, in one module's kernels:

    - a call of a lazily typed helper with a literal int argument: numba types it as
      ``Literal[int]`` and compiles the helper once more for it (``_add_range`` had 3
      signatures, ``_run_sum`` 4);
    - an array assigned into a slice (``a[i:j] = b``): numba compiles its shape-mismatch
      message, ``str`` of tuples, ~3.6 CPU-s per process.
    """
    import ast

    tree = ast.parse(source)
    funcs = _njit_functions(tree)
    found = []
    for node in tree.body:
        if not (isinstance(node, ast.FunctionDef) and node.name in funcs):
            continue
        for sub in ast.walk(node):
            if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Name):
                if sub.func.id in funcs and not funcs[sub.func.id]:
                    if any(isinstance(a, ast.Constant) and type(a.value) is int for a in sub.args):
                        found.append(f"line {sub.lineno}: {sub.func.id}(... literal int ...)")
            if isinstance(sub, ast.Assign) and not isinstance(sub.value, ast.Constant):
                for t in sub.targets:
                    if isinstance(t, ast.Subscript):
                        parts = t.slice.elts if isinstance(t.slice, ast.Tuple) else [t.slice]
                        if any(isinstance(p, ast.Slice) for p in parts):
                            found.append(f"line {sub.lineno}: slice assigned from an array")
    return found


def test_the_habit_check_finds_both_patterns():
    source = (
        "from numba import njit\n\n"
        "@njit(cache=True)\ndef h(a, lo):\n    return a[lo]\n\n"
        "@njit(cache=True, inline='always')\ndef g(a, lo):\n    return a[lo]\n\n"
        "@njit(cache=True)\ndef f(a, b):\n"
        "    a[1:3] = b\n    a[0] = 0.0\n    a[:] = 1.0\n"
        "    return h(a, 0) + g(a, 0) + h(a, b[0])\n"
    )
    assert _compile_habits(source) == [
        "line 13: slice assigned from an array",
        "line 16: h(... literal int ...)",
    ]


def test_the_scan_kernels_compile_each_helper_once():
    """One signature per helper and argument types, and no error-message compile."""
    for module in _SCAN_KERNEL_FILES:
        path = importlib.import_module(module).__file__
        assert path is not None
        with open(path, encoding="utf-8") as f:
            assert _compile_habits(f.read()) == [], module


def test_spad_says_whether_it_compiled(tmp_path):
    """``spad``'s JSON: compiled on an empty cache, loaded on the second run (numba's events)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "spadscan.cli", "spad", "--rows", "2", "--cols", "2"]
    cmd += ["--cycles", "10", "--json", "-"]
    said = []
    for _ in range(2):
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        doc = json.loads(out.stdout)
        said.append((doc["timing"]["kernels_compiled"], doc["elapsed_includes_compile"]))
    assert said == [(True, False), (False, False)]


def test_every_scan_kernel_compiles_with_the_shared_options():
    """numba keys the numpy functions and builtins it compiles for a kernel on the
    kernel's flags (spadbase.jit): one kernel with other options compiles them again."""
    import detector._kernels
    import detector._sfc64
    import optics.photon_flux
    import raycast._kernels
    import tdc._kernels
    from spadbase.jit import KERNEL

    modules = (detector._kernels, detector._sfc64, optics.photon_flux, raycast._kernels)
    # cache=True is the dispatcher's on-disk cache, not a target option
    want = {**{k: v for k, v in KERNEL.items() if k != "cache"}, "nopython": True}
    want["boundscheck"] = None
    seen = 0
    for module in (*modules, tdc._kernels):
        for name, d in vars(module).items():
            if not hasattr(d, "py_func") or d.py_func.__module__ != module.__name__:
                continue
            options = {k: v for k, v in d.targetoptions.items() if k != "inline"}
            assert options == want, (module.__name__, name, d.targetoptions)
            assert type(d._cache).__name__ != "NullCache", (module.__name__, name)
            seen += 1
    assert seen >= 60


def test_the_program_collects_garbage_less_often():
    """The console script raises the collector's threshold (spadscan.cli.collect_less)
    before any command runs; main, as a caller's interpreter runs it, leaves it alone."""
    code = (
        "import gc, json, spadscan.cli as c\n"
        "before = gc.get_threshold()\n"
        "c.main = lambda: print(json.dumps([before, gc.get_threshold()])) or 0\n"
        "c.entry()\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    before, during = json.loads(out)
    from spadscan.cli import GC_THRESHOLD

    assert before == [700, 10, 10] and during == list(GC_THRESHOLD)
