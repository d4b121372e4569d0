"""Estimate device memory before allocating anything, and refuse runs that cannot fit.

Everything here works on shapes: pass arrays or ``jax.ShapeDtypeStruct``s (for example
the output of ``jax.eval_shape(init, key)``) and nothing is allocated. Typical use before
a run::

    print(check_fits({"replay buffer": buffer_bytes(example, cfg.buffer),
                      "ensemble": tree_bytes(jax.eval_shape(init_state, key))}))

"Available" memory is, on a GPU, the allocator's ``bytes_limit`` from
``device.memory_stats()`` (with XLA's default preallocation, the pool JAX may use); on
the CPU it is ``MemAvailable`` from /proc/meminfo (or ``os.sysconf`` elsewhere).
"""

from __future__ import annotations

import math
import os

import jax
import numpy as np

_UNITS = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")


class DoesNotFit(MemoryError, ValueError):
    """The planned allocations exceed the usable memory of the device (one-line message)."""


def format_bytes(n: float) -> str:
    """Human-readable binary size: 512 B, 1.50 KiB, 45.6 MiB, 1.23 GiB."""
    n = float(n)
    if n < 1024:
        return f"{int(n)} B"
    e = min(int(math.log(n, 1024)), len(_UNITS) - 1)
    v = n / 1024**e
    if v >= 1023.995 and e < len(_UNITS) - 1:  # rounding would print "1024.00 KiB"
        e, v = e + 1, v / 1024
    digits = 2 if v < 10 else 1 if v < 100 else 0
    return f"{v:.{digits}f} {_UNITS[e]}"


def _leaf_bytes(x) -> int:
    """Bytes of one leaf (array, ShapeDtypeStruct, numpy or Python scalar)."""
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        shape, dtype = x.shape, x.dtype
    else:
        a = np.asarray(x)
        shape, dtype = a.shape, a.dtype
    return math.prod(int(d) for d in shape) * int(dtype.itemsize)


def tree_bytes(tree) -> int:
    """Total bytes of the leaves of a pytree of arrays or ``jax.ShapeDtypeStruct``s.

    Typed PRNG keys count their key data (8 bytes for threefry). ``None`` leaves count 0.
    """
    return sum(_leaf_bytes(x) for x in jax.tree.leaves(tree))


def buffer_bytes(example_transition, capacity: int) -> int:
    """Bytes of ``buffer_init(example_transition, capacity)`` from shapes only.

    capacity * (bytes of one transition) + two int32 counters. Valid for any capacity,
    including ones :func:`~hybrid_lmc_jax.training.buffer.buffer_init` would refuse.
    """
    return int(capacity) * tree_bytes(example_transition) + 2 * 4


def _device_name(device) -> str:
    """'cuda:0', 'cpu:0', ... for messages."""
    platform = "cuda" if device.platform == "gpu" else device.platform
    return f"{platform}:{device.id}"


def _host_available_bytes() -> int | None:
    """Available system RAM: MemAvailable from /proc/meminfo, else os.sysconf."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def device_memory_bytes(device=None) -> int | None:
    """Memory JAX may use on `device` (default: the first device), None if unknown.

    GPU/TPU: ``device.memory_stats()['bytes_limit']``; CPU: available system RAM.
    """
    device = jax.devices()[0] if device is None else device
    if device.platform == "cpu":
        return _host_available_bytes()
    try:
        stats = device.memory_stats() or {}
    except Exception:  # some backends raise instead of returning None
        return None
    limit = stats.get("bytes_limit")
    return int(limit) if limit else None


def _summary(items: dict[str, int]) -> str:
    """'a 1.2 GiB + b 3 MiB = 1.2 GiB'."""
    parts = " + ".join(f"{k} {format_bytes(v)}" for k, v in items.items())
    return f"{parts} = {format_bytes(sum(items.values()))}"


def _advice(items: dict[str, int]) -> str:
    """What to shrink: the largest item, with the flag that shrinks it."""
    name = max(items, key=items.get)
    share = items[name] / max(sum(items.values()), 1)
    lname = name.lower()
    flag = "--buffer" if "buffer" in lname else "--envs" if "env" in lname else "--buffer or --envs"
    return f"{name} is the largest ({share:.0%}): use a smaller {flag}"


def check_fits(
    items: dict[str, int], device=None, headroom: float = 0.8, available: int | None = None
) -> str:
    """Check that planned allocations fit in `headroom` of the device's memory.

    `items` maps a name ("replay buffer", "ensemble", "envs") to bytes. Returns one line,
    e.g. ``"replay buffer 1.23 GiB + ensemble 45.6 MiB = 1.27 GiB of 79.1 GiB on cuda:0"``.
    Raises :class:`DoesNotFit` (a MemoryError and a ValueError) when the sum exceeds
    ``headroom * available``. `available` overrides :func:`device_memory_bytes`; when the
    device's memory is unknown the check passes and the line says so.
    """
    if not 0 < headroom <= 1:
        raise ValueError(f"headroom must be in (0, 1], got {headroom}")
    bad = {k: v for k, v in items.items() if not isinstance(v, int | np.integer) or v < 0}
    if bad:
        raise ValueError(f"check_fits needs non-negative integer byte counts, got {bad}")
    items = {k: int(v) for k, v in items.items()}
    device = jax.devices()[0] if device is None else device
    where = _device_name(device)
    total = device_memory_bytes(device) if available is None else int(available)
    if total is None:
        return f"{_summary(items)} (memory of {where} unknown, not checked)"
    line = f"{_summary(items)} of {format_bytes(total)} on {where}"
    if sum(items.values()) > headroom * total:
        raise DoesNotFit(
            f"does not fit: {_summary(items)} > {headroom:.0%} of {format_bytes(total)} "
            f"on {where}; {_advice(items)}"
        )
    return line
