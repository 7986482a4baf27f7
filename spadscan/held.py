"""Ctrl-C held back while a library that swallows it imports (issue 16, item 11).

trimesh wraps whatever an optional import of its own raises, ``KeyboardInterrupt``
included, in a placeholder (~140 ``except BaseException`` sites), so a Ctrl-C
during its import (~0.5 s) was lost or came back later as a ``TypeError``
traceback. :func:`signals_held` defers SIGINT and SIGTERM over a block and raises
``KeyboardInterrupt`` once it is done if one arrived; :func:`held_import` imports
a module that way. ``spadscan.cli`` holds the start-up imports with it, and
``spadscan.scenes`` holds trimesh where a scan first needs it (a built-in scene
read from its cache needs none: ``spadscan.scenes._cache``).
"""

from __future__ import annotations

import importlib
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

__all__ = ["held_import", "signals_held"]


@contextmanager
def signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back over the block; raise ``KeyboardInterrupt`` after it
    if one arrived (not when the block raises: its exception wins).

    A signal whose disposition is "ignore" stays ignored (a background job ``cmd &`` of a
    script starts with SIGINT ignored; holding it back would turn it into an interrupt).
    Off the main thread, where no handler can be set, the block runs as it is.

    >>> with signals_held():
    ...     pass
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {
        sig: signal.signal(sig, lambda signum, frame: arrived.append(signum))
        for sig in (signal.SIGINT, signal.SIGTERM)
        if signal.getsignal(sig) is not signal.SIG_IGN
    }
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if arrived:
        raise KeyboardInterrupt


def held_import(name: str) -> ModuleType:
    """``importlib.import_module(name)`` with Ctrl-C held back (:func:`signals_held`).

    >>> held_import("json").__name__
    'json'
    """
    with signals_held():
        return importlib.import_module(name)
