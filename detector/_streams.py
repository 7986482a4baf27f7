"""Blocks of random variates for the SPAD Monte-Carlo, made ahead on a helper thread (private).

A *stream* is a sequence of blocks; block ``k`` is made by ``make(k, g)``
from the stream's generator ``g = k % n_gens``, and the blocks of one
generator are made in order. The consumer (the thread that runs the kernel
``advance``) takes the blocks of a stream strictly in order. What a block
holds therefore depends on ``k`` and on the generators' seeds only, never on
when or by which thread it was made: with one helper thread, without it, or
under any scheduling, a seed gives the same blocks (tested).

:class:`Producer` holds the streams of one run. The consumer's
:meth:`Producer.take` returns the next block of a stream, making it in place
if nobody has started it, and, while another thread is making it, makes the
next free block of another stream instead of idling. One daemon helper
thread per process (:func:`attach`) makes free blocks of the attached
producers up to a few blocks ahead of their consumers. The block makers
release the GIL (``numpy.random`` fills and the ``nogil`` kernels), so the
helper and the consumer run on two cores.
"""

from __future__ import annotations

import collections
import os
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
from numpy.random.bit_generator import ISeedSequence

from detector import _sfc64

__all__ = [
    "ChildGenerators",
    "Producer",
    "Stream",
    "attach",
    "buffer",
    "default_threads",
    "release",
    "scratch",
]


def default_threads() -> int:
    """Threads a run uses by default: 2 (the consumer and one helper) on a multi-core machine."""
    return 2 if (os.cpu_count() or 1) >= 2 else 1


class _Words(ISeedSequence):
    """Words of one ``SeedSequence``'s output, handed to a bit generator as its seed."""

    __slots__ = ("_words",)

    def __init__(self, words: np.ndarray) -> None:
        self._words = words  # uint64

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        words = self._words.view(np.dtype(dtype))
        if n_words > words.shape[0]:  # pragma: no cover - numpy's generators ask for 2-4
            raise ValueError(f"a child seed holds {words.shape[0]} words, not {n_words}")
        return words[:n_words].copy()


class ChildGenerators:
    """``n`` independent generators derived from ``rng``, each made on first use.

    Four 64-bit draws from ``rng``'s bit generator (it advances by exactly
    that) are the entropy of one ``numpy.random.SeedSequence``; its first
    ``4 n`` output words seed the children, words ``4i .. 4i+3`` generator
    ``i``, a ``numpy.random.Generator(numpy.random.SFC64(...))``. (Spawning a
    seed sequence per child costs three times as much; the output words of a
    seed sequence are independent by design.) SFC64 is numpy's fastest bit
    generator (a fifth faster than PCG64 per variate here; it passes PractRand
    and TestU01 BigCrush), whatever the bit generator of ``rng``.

    Two threads fill blocks from two of these generators at once, and a
    generator's state lives inside its Python objects: objects allocated one
    after the other share cache lines, and every draw would then move a line
    between the cores (false sharing; it halved the fill rate). So a new
    generator whose objects come within a cache line of another one's is made
    again (from the same seed: the same stream) while the first stays alive as
    a spacer.
    """

    _LINE = 64  # bytes

    def __init__(self, rng: np.random.Generator, n: int) -> None:
        entropy = rng.bit_generator.random_raw(4).view(np.uint32)
        self._words = np.random.SeedSequence(entropy).generate_state(4 * n, np.uint64)
        self._gens: list[np.random.Generator | None] = [None] * n
        # the generators' states for detector._sfc64.fill, 16 words (128 bytes) apart:
        # two threads advancing two of them never share a cache line
        self._states = np.zeros(16 * n, np.uint64)
        self._made = [False] * n
        self._spans: list[tuple[int, int]] = []
        self._spacers: list[object] = []
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._gens)

    def __getitem__(self, i: int) -> np.random.Generator:
        gen = self._gens[i]
        if gen is not None:
            return gen
        with self._lock:
            gen = self._gens[i]
            if gen is None:
                for _ in range(8):
                    seed = _Words(self._words[4 * i : 4 * i + 4])
                    gen = np.random.Generator(np.random.SFC64(cast(Any, seed)))
                    own = [(id(o) - self._LINE, id(o) + sys.getsizeof(o) + self._LINE)
                           for o in (gen, gen.bit_generator)]  # fmt: skip
                    if not any(a < d and c < b for a, b in own for c, d in self._spans):
                        break
                    self._spacers.append(gen)
                self._spans += own
                self._gens[i] = gen
        assert gen is not None
        return gen

    def state(self, i: int) -> np.ndarray:
        """Generator ``i``'s SFC64 state ``(a, b, c, w)`` for ``detector._sfc64.fill``.

        The same stream as ``self[i]`` (the same seed), kept apart from it: a
        block filled by ``fill(self.state(i), u, e)`` holds the values of
        ``self[i].random(out=u)`` and then ``.standard_exponential(out=e)``
        of a fresh ``self[i]``; a run uses one of the two forms per generator.
        The array is advanced in place by every fill.
        """
        st = self._states[16 * i : 16 * i + 4]
        if not self._made[i]:
            with self._lock:
                if not self._made[i]:
                    seed = _Words(self._words[4 * i : 4 * i + 4])
                    st[:] = _sfc64.state_of(np.random.SFC64(cast(Any, seed)))
                    self._made[i] = True
        return st


class _Failed:
    """A block whose maker raised; the consumer re-raises."""

    __slots__ = ("error",)

    def __init__(self, error: BaseException) -> None:
        self.error = error


class Stream:
    """One stream of blocks (see the module notes).

    Parameters
    ----------
    name : str
        For messages.
    n_gens : int
        Block ``k`` is made from generator ``k % n_gens``; more than one lets
        threads make consecutive blocks at once.
    make : callable
        ``make(k, g) -> block``, from generator ``g`` of the stream; must
        only read that generator and data fixed for the run.
    lead : int
        Blocks the helper may make ahead of the consumer.
    urgent : int
        Below this many blocks ahead the stream goes first (default ``lead``).
    needed : callable or None
        ``needed(k) -> bool``: False once block ``k`` can no longer be needed
        (the helper stops there; the consumer may still ask for it).
    """

    __slots__ = (
        "name", "n_gens", "make", "lead", "urgent", "needed", "next_k", "busy", "ready", "want"
    )  # fmt: skip

    def __init__(
        self,
        name: str,
        n_gens: int,
        make: Callable[[int, int], Any],
        lead: int,
        needed: Callable[[int], bool] | None = None,
        urgent: int | None = None,
    ) -> None:
        self.name = name
        self.n_gens = n_gens
        self.make = make
        self.lead = lead
        self.urgent = lead if urgent is None else urgent
        self.needed = needed
        self.next_k = 0  # next block to start
        self.busy = [False] * n_gens  # a block of this generator is being made
        self.ready: dict[int, Any] = {}
        self.want = 0  # next block the consumer takes

    def _free(self) -> bool:
        return not self.busy[self.next_k % self.n_gens]


# One lock for the state of every producer, of the helper and of the pool. The
# helper waits on _WORK, a consumer on its producer's condition; each is woken
# only when it may have something to do (a wake-up costs the other thread the GIL).
_LOCK = threading.Lock()
_WORK = threading.Condition(_LOCK)
_ACTIVE: list[Producer] = []
_HELPER: threading.Thread | None = None
_HELPER_IDLE = [False]

# --- block memory ------------------------------------------------------------
# Blocks are a few hundred kB. Fresh memory for each would be cheap on the
# consumer's thread but not on the helper's (its malloc arena gives pages back
# and takes them again: with transparent huge pages each fault zeroes 2 MB), and
# an array the consumer has just read is hot in the other core's cache. So used
# arrays go to a first-in-first-out pool and come back out only behind
# _POOL_DEPTH others of their kind (the pool keeps a few MB).
_POOL_DEPTH = 4
_POOL: dict[tuple[int, int, int], collections.deque[np.ndarray]] = {}
_SCRATCH = threading.local()


def buffer(size: int, dtype: Any = np.float64) -> np.ndarray:
    """A (size,) array for a new block (uninitialised), from the pool or new."""
    dt = np.dtype(dtype)
    key = (dt.num, dt.itemsize, size)
    with _LOCK:
        q = _POOL.get(key)
        if q is not None and len(q) > _POOL_DEPTH:
            return q.popleft()
    return np.empty(size, dtype)


def release(*arrays: np.ndarray) -> None:
    """Give back the arrays of a block that nobody reads any more."""
    with _LOCK:
        for a in arrays:
            dt = a.dtype
            q = _POOL.setdefault((dt.num, dt.itemsize, a.shape[0]), collections.deque())
            if len(q) <= _POOL_DEPTH + 2:
                q.append(a)


def scratch(n: int, size: int) -> tuple[np.ndarray, ...]:
    """``n`` (size,) arrays private to the calling thread, reused from call to call."""
    bufs: tuple[np.ndarray, ...] = getattr(_SCRATCH, "bufs", ())
    if len(bufs) < n or bufs[0].shape[0] < size:
        bufs = _SCRATCH.bufs = tuple(np.empty(size) for _ in range(n))
    return bufs


# --- the hand-over ------------------------------------------------------------


class Producer:
    """The streams of one run and the hand-over of their blocks to the consumer."""

    def __init__(self, streams: Sequence[Stream]) -> None:
        self.streams = list(streams)
        self.closed = False
        self.attached = False
        self.waiting = False  # the consumer waits for a block
        self._ready = threading.Condition(_LOCK)

    # --- called with _LOCK held -------------------------------------------------

    def _claim(self, st: Stream, ahead: int) -> tuple[Stream, int, int] | None:
        # ahead: 0 for the consumer's own block, else the most blocks ahead
        k = st.next_k
        if not st._free():
            return None
        if ahead and (k >= st.want + ahead or (st.needed is not None and not st.needed(k))):
            return None
        st.next_k += 1
        g = k % st.n_gens
        st.busy[g] = True
        return st, k, g

    def pick(self) -> tuple[Stream, int, int] | None:
        """A block to make ahead of the consumer, or None: first the streams
        (in their order) with fewer than ``urgent`` blocks ahead, then up to
        their ``lead``. The helper thus keeps every stream a little ahead
        before it runs far ahead on one (whose blocks the consumer would then
        work through alone at the end)."""
        if self.closed:
            return None
        for st in self.streams:
            task = self._claim(st, st.urgent)
            if task is not None:
                return task
        for st in self.streams:
            task = self._claim(st, st.lead)
            if task is not None:
                return task
        return None

    def _wake_helper(self) -> None:
        if self.attached and _HELPER_IDLE[0]:
            _WORK.notify()

    def _finish(self, task: tuple[Stream, int, int], block: Any) -> None:
        st, k, g = task
        st.busy[g] = False
        if not self.closed:
            st.ready[k] = block
        if self.waiting:
            self._ready.notify()
        self._wake_helper()  # the generator is free for the stream's next block

    # --- any thread --------------------------------------------------------------

    def make(self, task: tuple[Stream, int, int]) -> None:
        """Make the block of ``task`` (call without the lock) and hand it over."""
        st, k, g = task
        interrupt: BaseException | None = None
        try:
            block = st.make(k, g)
        except BaseException as exc:  # handed to the consumer
            block = _Failed(exc)
            # a Ctrl-C, also one numba wrapped in a SystemError (its handler ran while a
            # kernel's dispatcher was calling back into Python)
            if isinstance(exc, (KeyboardInterrupt, SystemExit)) or isinstance(
                exc.__cause__, KeyboardInterrupt
            ):
                interrupt = exc
        with _LOCK:
            self._finish(task, block)
        if interrupt is not None and threading.current_thread() is threading.main_thread():
            # a Ctrl-C lands in the main thread, here also while it makes another stream's
            # block ahead: handed over only, it was lost when that block was never taken
            raise interrupt

    def take(self, st: Stream) -> Any:
        """The consumer's next block of ``st``: made here if nobody has started it."""
        k = st.want
        _LOCK.acquire()
        try:
            while True:
                block = st.ready.pop(k, None)
                if block is not None:
                    st.want = k + 1
                    self._wake_helper()  # it may go one block further
                    if isinstance(block, _Failed):
                        raise block.error
                    return block
                task = self._claim(st, 0) if st.next_k == k else None
                if task is None:
                    # another thread makes block k (or the block before it on the
                    # same generator): make another stream's next block meanwhile
                    task = self.pick()
                if task is None:
                    self.waiting = True
                    self._ready.wait()
                    self.waiting = False
                    continue
                _LOCK.release()
                try:
                    self.make(task)
                finally:
                    _LOCK.acquire()
        finally:
            _LOCK.release()

    def close(self) -> None:
        """Stop making blocks for this run (idempotent)."""
        with _LOCK:
            self.closed = True
            if self in _ACTIVE:
                _ACTIVE.remove(self)
            for st in self.streams:
                st.ready.clear()


def _helper_loop() -> None:  # pragma: no cover - runs in the helper thread
    _LOCK.acquire()
    try:
        while True:
            task = prod = None
            for prod in _ACTIVE:
                task = prod.pick()
                if task is not None:
                    break
            if task is None or prod is None:
                _HELPER_IDLE[0] = True
                _WORK.wait()
                _HELPER_IDLE[0] = False
                continue
            _LOCK.release()
            try:
                prod.make(task)
            finally:
                _LOCK.acquire()
    finally:
        _LOCK.release()


def attach(prod: Producer) -> None:
    """Let the process's helper thread make blocks of ``prod`` ahead (starts it on first use)."""
    global _HELPER
    with _LOCK:
        if _HELPER is None or not _HELPER.is_alive():
            _HELPER = threading.Thread(target=_helper_loop, name="detector-streams", daemon=True)
            _HELPER.start()
        prod.attached = True
        _ACTIVE.append(prod)
        _WORK.notify()


def _after_fork() -> None:  # pragma: no cover - child process after fork
    global _LOCK, _WORK, _HELPER
    _LOCK = threading.Lock()
    _WORK = threading.Condition(_LOCK)
    _ACTIVE.clear()
    _HELPER = None
    _HELPER_IDLE[0] = False


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)
