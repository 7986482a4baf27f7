"""The ``spadscan`` command line: subcommands, shared options, the error boundary.

Every subcommand takes ``--preset``, ``--config`` and repeatable ``--set``
(docs/architecture.md, Fixed config keys). A :class:`~spadbase.errors.SpadscanError` or ``OSError``
becomes one line on stderr and exit code 2; anything else is a bug and keeps
its traceback (exit 1). Ctrl-C and SIGTERM end the run with one line and exit
code 130 (the finished work kept, temporaries removed); warnings print as one
``spadscan: warning:`` line.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import signal
import sys
import threading
import warnings
from collections.abc import Sequence
from typing import Any

from spadbase.errors import SpadscanError
from spadscan import __version__
from spadscan.held import signals_held

__all__ = ["main", "entry", "exit_now", "run_as_main", "collect_less", "COMMANDS", "GC_THRESHOLD"]

# Subcommand name -> module in spadscan.commands with add_arguments(parser) and run(args) -> int.
COMMANDS: dict[str, str] = {
    "power-ratio": "spadscan.commands.power_ratio",
    "spad": "spadscan.commands.spad",
    "histogram": "spadscan.commands.histogram",
    "scan": "spadscan.commands.scan",
    "lab": "spadscan.commands.lab",
    "synth-measurement": "spadscan.commands.synth_measurement",
    "check-measurement": "spadscan.commands.check_measurement",
    "import": "spadscan.commands.import_data",
    "sweep": "spadscan.commands.sweep",
    "calibrate": "spadscan.commands.calibrate",
    "predict": "spadscan.commands.predict",
    "compile": "spadscan.commands.compile",  # numba's kernels ahead of a first run (issue 15)
}


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


class _PresetAction(argparse.Action):
    """``--preset NAME``, remembering that it was given (a config file's ``preset`` line
    replaces only the default: ``spadscan.config.load_config``)."""

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        setattr(namespace, self.dest, values)
        namespace.preset_given = True


def _add_common(p: argparse.ArgumentParser, default_preset: str) -> None:
    g = p.add_argument_group("configuration")
    g.add_argument(
        "--preset",
        default=default_preset,
        action=_PresetAction,
        help=f"preset name [{default_preset}, or the --config file's preset line]",
    )
    p.set_defaults(preset_given=False)
    g.add_argument(
        "--config",
        dest="configs",
        action="append",
        default=[],
        metavar="FILE.toml",
        help="TOML file applied after the preset (repeatable: layered in order, a later one wins)",
    )
    g.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one key (repeatable; a later one wins)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="more detail on errors")


def command_in(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option), or None.

    >>> command_in(["scan", "--out", "x"]), command_in(["--version"]), command_in(["nope"])
    ('scan', None, None)
    """
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or with ``command`` only of that one.

    Each subcommand's module is imported to add its options; naming the command
    (what :func:`main` does) leaves the other modules unimported (issue 15: imports
    a command does not need are not made). Its parser parses ``command`` as the full
    one does; the others are then bare names.
    """
    parser = _Parser(prog="spadscan", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"spadscan {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module_name in COMMANDS.items():
        if command is not None and name != command:
            sub.add_parser(name)
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.__doc__)
        _add_common(p, module.DEFAULT_PRESET)
        module.add_arguments(p)
        p.set_defaults(_run=module.run, _default_preset=p.get_default("preset"))
    return parser


def _format_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    line: str | None = None,
) -> str:
    """A warning as one line, like an error: no Python source line or file name."""
    return f"spadscan: warning: {message}\n"


def _terminate(signum: int, frame: Any) -> None:
    """SIGTERM ends the run as Ctrl-C does: cleanup runs (temporaries go, the lock is
    dropped, the workers are stopped) instead of the process vanishing mid-write."""
    raise KeyboardInterrupt


def _redeliver_interrupts(unraisable: Any, previous: Any = sys.__unraisablehook__) -> None:
    """``sys.unraisablehook`` for a run: a Ctrl-C that landed in a ctypes callback comes back.

    A signal's ``KeyboardInterrupt`` raised inside a callback from C (numba's object-cache
    hooks, which llvmlite calls as each kernel is loaded or compiled, most of a run's
    first seconds) cannot leave it: ctypes prints it as "Exception ignored on calling
    ctypes callback function" with a traceback, and the run goes on. Here its signal is
    sent again a millisecond later (SIGINT, or SIGTERM where SIGINT is ignored), so the
    ``KeyboardInterrupt`` comes outside the callback (a later callback sends it on again);
    every other
    unraisable exception goes to ``previous``, the hook that was there before.
    """
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        for sig in (signal.SIGINT, signal.SIGTERM):
            if callable(signal.getsignal(sig)):
                # from another thread: raised here, the handler would run in this hook
                threading.Timer(0.001, os.kill, (os.getpid(), sig)).start()
                return
    previous(unraisable)


# Imported while Ctrl-C is held back: trimesh wraps whatever an optional import of
# its own raises, KeyboardInterrupt included, in a placeholder (~140 `except
# BaseException` sites), so a Ctrl-C during its import (~0.6 s, in the first ~2 s of
# a run) was lost or came back later as a TypeError traceback (issue 16, item 11).
_HELD_IMPORTS: tuple[str, ...] = ("numpy", "trimesh")
# Commands that load no scene, so never trimesh (nor the scipy.spatial / optimize /
# ndimage it imports, ~0.5 s): only numpy is held for them, and for a bare
# ``spadscan --help`` (tests/spadscan/test_cli_imports.py runs them and checks).
WITHOUT_SCENES: frozenset[str] = frozenset({"spad"})
# Commands whose scene loading holds trimesh back itself, where it first needs it
# (spadscan.scenes): a built-in scene read from its cache needs none, so a warm
# ``spadscan scan`` imports neither trimesh nor those scipy modules (~0.3 CPU-s, issue 15).
SCENES_HOLD_TRIMESH: frozenset[str] = frozenset({"scan"})


def held_imports(command: str | None) -> tuple[str, ...]:
    """What :func:`_start` imports with Ctrl-C held back for ``command``.

    >>> held_imports("spad"), held_imports("scan"), held_imports("lab")
    (('numpy',), ('numpy',), ('numpy', 'trimesh'))
    """
    if command is None or command in WITHOUT_SCENES | SCENES_HOLD_TRIMESH:
        return tuple(n for n in _HELD_IMPORTS if n != "trimesh")
    return _HELD_IMPORTS


def _start(build: Any, held: Sequence[str] = _HELD_IMPORTS) -> argparse.ArgumentParser:
    """Build the parser and import ``held`` with SIGINT and SIGTERM held back.

    A Ctrl-C (or SIGTERM) that arrives meanwhile is raised as ``KeyboardInterrupt`` as soon as
    the imports are done, so it is never swallowed by a library's import. A signal whose
    inherited disposition is "ignore" is left ignored (:func:`spadscan.held.signals_held`).
    """
    with signals_held():
        parser = build()
        for name in held:
            importlib.import_module(name)
    return parser


def _interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is a Ctrl-C in disguise.

    A Ctrl-C whose handler runs while a numba kernel boxes its results (the handler raises
    between the Python calls that make the returned tuple) comes back as ``SystemError:
    CPUDispatcher(...) returned a result with an exception set``, the ``KeyboardInterrupt``
    as its cause (CPython's ``_Py_CheckFunctionResult``); seen on ``tdc.group_edges``.
    """
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; return its exit code (2: the user's error, 130: interrupted)."""
    warnings.formatwarning = _format_warning
    main_thread = threading.current_thread() is threading.main_thread()
    sigterm_ours = main_thread and signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN
    previous = signal.signal(signal.SIGTERM, _terminate) if sigterm_ours else None
    unraisable_hook = sys.unraisablehook
    sys.unraisablehook = functools.partial(_redeliver_interrupts, previous=unraisable_hook)
    try:
        words = sys.argv[1:] if argv is None else list(argv)
        command = command_in(words)
        parser = _start(lambda: build_parser(command), held_imports(command))
        args = parser.parse_args(words)
        return _run(args)
    except KeyboardInterrupt:
        # also while the commands' modules are still importing (the first ~2 s)
        print("spadscan: interrupted", file=sys.stderr)
        return 130
    except SystemError as exc:
        if not _interrupted(exc):
            raise
        print("spadscan: interrupted", file=sys.stderr)
        return 130
    finally:
        sys.unraisablehook = unraisable_hook
        if previous is not None:  # a caller's own handler comes back (tests call main)
            signal.signal(signal.SIGTERM, previous)


def _run(args: argparse.Namespace) -> int:
    from spadscan.commands._common import check_file_outputs

    try:
        # every command's --json / --plot is proven writable before any work
        check_file_outputs(args)
        if getattr(args, "configs", None):  # a config file may name its preset
            from spadscan.config import effective_preset

            # given: by the common option, or by a command's own (``import``'s, after the
            # instrument name), which leaves something other than the default
            given = args.preset_given or args.preset != getattr(args, "_default_preset", None)
            args.preset_given = given
            args.preset = effective_preset(args.preset, args.configs, preset_is_default=not given)
        return int(args._run(args))
    except SpadscanError as exc:
        print(f"spadscan: error: {exc}", file=sys.stderr)
        if args.verbose:
            for note in getattr(exc, "__notes__", []):
                print(f"  {note}", file=sys.stderr)
        return 2
    except MemoryError:
        print(
            "spadscan: error: out of memory; reduce the work (scan.cycles_per_position, "
            "numerics.rays, ambient.irradiance_w_m2) or --workers",
            file=sys.stderr,
        )
        return 2
    except OSError as exc:
        where = f" {exc.filename}:" if exc.filename else ""
        print(f"spadscan: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 2


# Python's cyclic garbage collector: a first collection after this many net allocations
# (CPython's default: 700), the older generations after 10 of the younger as by default.
GC_THRESHOLD: tuple[int, int, int] = (30_000, 10, 10)


def collect_less() -> None:
    """Make the process's cyclic garbage collections rarer (:data:`GC_THRESHOLD`).

    numba's compiler allocates millions of short-lived objects (its IR, types,
    llvmlite's instructions): at CPython's default threshold a cold column of the
    default scan ran ~2700 young and 20 full collections, the full ones walking the
    whole heap of numba, numpy and the scene, 3.4 of its ~35 CPU-s; at 30 000 the
    collector takes ~1.1 CPU-s, the peak memory grows by ~25 MB (415 -> 440 MB),
    nothing else changes (issue 15: the first run). Forked workers and compile
    helpers inherit it. Set by the program's entry points, not by :func:`main`
    (a caller's own interpreter keeps its settings).
    """
    import gc

    gc.set_threshold(*GC_THRESHOLD)


def entry() -> None:
    """The ``spadscan`` program (pyproject's console script): :func:`collect_less`,
    :func:`main`, then :func:`exit_now` with its code."""
    collect_less()
    exit_now(main())


def exit_now(code: int) -> None:
    """End the process with ``code`` without tearing the interpreter down.

    Every file of the command is complete and closed by the time :func:`main` returns.
    What normally follows, Python's finalization, only frees memory: its garbage
    collections walk the ~190 000 objects a scan leaves (numba, matplotlib, the scene)
    and it clears every module, ~0.5 CPU-s after a warm ``spadscan scan`` (issue 15).
    So the steps of finalization that matter run as Python runs them: ``threading``'s
    shutdown (its own exit hooks first, which tell the thread pools' idle workers to
    stop, then every other non-daemon thread joined), the ``atexit`` functions
    (multiprocessing's, logging's), stdout and stderr flushed; then ``os._exit``.
    An exception that escapes :func:`main` (a bug) never gets here: the normal exit
    and its traceback.
    """
    shutdown = getattr(threading, "_shutdown", None)  # what Py_FinalizeEx calls first
    if shutdown is None:  # not CPython: the normal exit
        sys.exit(code)
    shutdown()
    import atexit
    import os

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`| head`) or stream
            pass
    os._exit(code)


def run_as_main() -> None:
    """``python -m spadscan.cli``: :func:`collect_less`, :func:`main`, then :func:`exit_now`.

    CPython (3.8 to at least 3.11, ``Python/pythonrun.c``, ``run_eval_code_obj``) sets
    its "unhandled Ctrl-C" flag whenever a ``KeyboardInterrupt`` leaves an ``exec`` of a
    string (dataclasses, numba and others generate code that way), even when a caller
    catches it later, and only the next such ``exec`` clears it. Under ``python -m`` the
    interpreter checks that flag at exit (``Modules/main.c``, ``Py_RunMain``) and kills
    itself with SIGINT: an interrupt that :func:`main` had handled, printed as one line
    and turned into 130 came back as death by signal (-2) when the Ctrl-C landed inside
    such generated code. An ``exec`` of our own clears the stale flag (``exit_now``'s
    ``os._exit`` never reaches that check, its normal-exit fallback does). The console
    script ``spadscan`` runs as a file, whose exit path does not look at the flag.
    """
    collect_less()
    try:
        code = main()
    finally:
        exec("pass")  # clears the stale flag (above): not a KeyboardInterrupt of ours
    exit_now(code)


if __name__ == "__main__":
    run_as_main()
