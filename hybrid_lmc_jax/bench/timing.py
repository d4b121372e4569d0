"""The bench's clocks: a soft section :class:`Budget`, warm-up-then-median timing of a
synchronized call (:func:`timed`), ahead-of-time compilation, its one-line log, and
:class:`SectionInterrupted` (a SIGINT that keeps a section's partial result)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import jax

_T0 = time.monotonic()


def log(msg: str) -> None:
    """One progress line on stdout, stamped with the seconds since the bench started."""
    print(f"[bench {time.monotonic() - _T0:7.1f}s] {msg}", flush=True)


class Budget:
    """A soft time budget, checked between measurements."""

    def __init__(self, seconds: float):
        self.seconds = float(seconds)
        self.t0 = time.monotonic()

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    @property
    def left(self) -> float:
        return self.seconds - self.elapsed


class SectionInterrupted(KeyboardInterrupt):
    """A SIGINT (Ctrl-C, a job's deadline) that stopped a section which kept what it had
    measured: ``partial`` is the section's ``{params, rows, summary}``. Still a
    KeyboardInterrupt, so the bench stops after this section and exits 130."""

    def __init__(self, partial: dict):
        super().__init__("interrupted; what was measured is kept")
        self.partial = partial


def err(e: BaseException) -> str:
    """An exception as one line ("Type: first line", at most 500 characters)."""
    line = str(e).strip().splitlines()
    return f"{type(e).__name__}: {line[0] if line else ''}"[:500]


def median_of(xs) -> float:
    return float(statistics.median(xs))


def block_ready(x):
    return jax.block_until_ready(x)


def timed(call: Callable[[], Any], reps: int) -> tuple[float, list[float], Any]:
    """(first call s, [rep s], last output): one untimed-for-the-median warm-up call, then
    ``reps`` timed calls, each synchronized before the clock is read."""
    t = time.perf_counter()
    out = block_ready(call())
    first = time.perf_counter() - t
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        out = block_ready(call())
        times.append(time.perf_counter() - t)
    return first, times, out


def threaded(step, state):
    """A call() running ``step`` on the state the previous call returned: for timing a
    program that donates its state (``loop.build_program``'s chunk), which cannot be
    called twice on one state. ``step(state) -> (state, out)``."""
    box = [state]

    def call():
        box[0], out = step(box[0])
        return box[0], out

    return call


def compile_ahead(jitted, *args):
    """(compiled, seconds): trace + lower + XLA compile, ahead of time."""
    t = time.perf_counter()
    c = jitted.lower(*args).compile()
    return c, time.perf_counter() - t


def fetch(x):
    """``x`` on the host, once the device has computed it."""
    return jax.device_get(block_ready(x))
