"""A circular replay buffer that lives on the device, as pure functions of a pytree state.

The buffer stores any pytree of transitions (for example :class:`Transition`); every leaf
gets a leading capacity axis. All functions are jit-able with static shapes and no host
syncs, and return new states, so the caller can donate the old one::

    state = buffer_init(Transition(obs=jnp.zeros(15), ...), capacity=1_000_000)
    insert = jax.jit(buffer_insert, donate_argnums=0)
    state = insert(state, batch)                     # batch leaves: (n, ...)
    mb = buffer_sample_members(state, key, 10, 256)  # leaves: (10, 256, ...)

Positions are int32 (capacity < 2**31) and all index arithmetic is written so that it
cannot overflow int32 even at that limit. Sampling an empty buffer returns entry 0 (zeros):
the caller is expected to start updates only after a warm-up fill.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hybrid_lmc_jax.agents.sac import Transition  # noqa: E402,F401  (the stored pytree)

DEFAULT_CAPACITY = 1_000_000
_MAX_CAPACITY = 2**31 - 1


@struct.dataclass
class BufferState:
    """Replay buffer contents, next write position and number of filled entries."""

    data: Any  # pytree of arrays, each with leading axis `capacity`
    insert_pos: jax.Array  # int32 (), where the next transition goes
    size: jax.Array  # int32 (), filled entries, saturates at capacity

    @property
    def capacity(self) -> int:
        """Static capacity, read from the leading axis of the stored leaves."""
        return int(jax.tree.leaves(self.data)[0].shape[0])

    @property
    def capacity_of_runs(self) -> int:
        """Capacity of a buffer batched over runs (the stored leaves' second axis)."""
        return int(jax.tree.leaves(self.data)[0].shape[1])


def _spec(x) -> jax.ShapeDtypeStruct:
    """Shape and dtype of an array, a ShapeDtypeStruct or a Python/numpy scalar."""
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return jax.ShapeDtypeStruct(tuple(x.shape), x.dtype)
    return jax.ShapeDtypeStruct(np.shape(x), jnp.asarray(x).dtype)


def buffer_init(example_transition, capacity: int = DEFAULT_CAPACITY) -> BufferState:
    """An empty buffer: zeros of shape (capacity, *leaf.shape) in each leaf's dtype.

    `example_transition` is one unbatched transition (arrays, scalars or
    ``jax.ShapeDtypeStruct``s). Call under ``jax.eval_shape`` to get sizes without
    allocating; :func:`hybrid_lmc_jax.training.memory.buffer_bytes` does that.
    """
    capacity = int(capacity)
    if not 1 <= capacity <= _MAX_CAPACITY:
        raise ValueError(f"buffer capacity must be in [1, 2**31 - 1], got {capacity}")
    if not jax.tree.leaves(example_transition):
        raise ValueError("buffer_init needs an example transition with at least one array")

    def zeros(x):
        s = _spec(x)
        return jnp.zeros((capacity, *s.shape), s.dtype)

    data = jax.tree.map(zeros, example_transition)
    return BufferState(data=data, insert_pos=jnp.int32(0), size=jnp.int32(0))


def _batch_size(state: BufferState, batch) -> int:
    """Leading size n of `batch`, after checking it matches the buffer's structure."""
    data_leaves, data_def = jax.tree_util.tree_flatten_with_path(state.data)
    batch_leaves, batch_def = jax.tree.flatten(batch)
    if data_def != batch_def:
        raise ValueError(f"batch structure {batch_def} does not match the buffer's {data_def}")
    sizes = set()
    for (path, x), b in zip(data_leaves, batch_leaves, strict=True):
        if np.ndim(b) != x.ndim or tuple(np.shape(b)[1:]) != x.shape[1:]:
            key = jax.tree_util.keystr(path)
            raise ValueError(
                f"batch leaf {key} has shape {np.shape(b)}, expected (n, *{x.shape[1:]})"
            )
        sizes.add(int(np.shape(b)[0]))
    if len(sizes) != 1:
        raise ValueError(f"batch leaves disagree on the leading size: {sorted(sizes)}")
    n = sizes.pop()
    if not 1 <= n <= state.capacity:
        raise ValueError(f"insert of {n} transitions into a buffer of capacity {state.capacity}")
    return n


def _write_wrapped(data, batch, pos, capacity: int, n: int):
    """Scatter write at (pos + i) mod capacity, i < n, without int32 overflow."""
    i = jnp.arange(n, dtype=jnp.int32)
    room = capacity - pos  # > 0: entries before the wrap
    idx = jnp.where(i < room, pos + i, i - room)
    return jax.tree.map(lambda x, b: x.at[idx].set(b, unique_indices=True), data, batch)


def buffer_insert(state: BufferState, batch) -> BufferState:
    """Write a batch of n transitions (leaves (n, ...), 1 <= n <= capacity) circularly.

    One index scatter at (insert_pos + i) mod capacity, so the write wraps around the end
    and the oldest entries are overwritten. ``size`` saturates at capacity. Batch leaves
    are cast to the buffer's dtypes. n is static, so each distinct n compiles once.
    A single scatter, not a ``lax.cond`` between a contiguous ``dynamic_update_slice``
    and the wrapped scatter: XLA copied the whole buffer through that conditional (the
    compiled chunk's temp held a second buffer, ~126 B a transition), where a scatter
    into a donated buffer is done in place.
    """
    n = _batch_size(state, batch)
    capacity = state.capacity
    batch = jax.tree.map(lambda x, b: jnp.asarray(b, x.dtype), state.data, batch)
    pos = state.insert_pos.astype(jnp.int32)
    room = capacity - pos
    data = _write_wrapped(state.data, batch, pos, capacity, n)
    new_pos = jnp.where(n < room, pos + n, n - room).astype(jnp.int32)
    size = state.size.astype(jnp.int32)
    new_size = jnp.where(n >= capacity - size, capacity, size + n).astype(jnp.int32)
    return state.replace(data=data, insert_pos=new_pos, size=new_size)


def _gather(state: BufferState, idx: jax.Array):
    """Entries at `idx` (any shape) of every leaf: leaves (*idx.shape, ...)."""
    return jax.tree.map(lambda x: jnp.take(x, idx, axis=0, mode="clip"), state.data)


def _indices(state: BufferState, key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Uniform int32 indices in [0, size) (all 0 while the buffer is empty)."""
    return jax.random.randint(key, shape, 0, jnp.maximum(state.size, 1), dtype=jnp.int32)


def buffer_sample(state: BufferState, key: jax.Array, batch_size: int):
    """A uniform minibatch (with replacement) from the filled part: leaves (batch_size, ...)."""
    return _gather(state, _indices(state, key, (int(batch_size),)))


def buffer_sample_members(state: BufferState, key: jax.Array, num_members: int, batch_size: int):
    """One independent minibatch per ensemble member: leaves (num_members, batch_size, ...).

    Member m draws with ``jax.random.split(key, num_members)[m]``, so its minibatch does
    not depend on how many members there are after it.
    """
    keys = jax.random.split(key, int(num_members))
    idx = jax.vmap(lambda k: _indices(state, k, (int(batch_size),)))(keys)
    return _gather(state, idx)


def buffer_sample_many(
    state: BufferState, key: jax.Array, num_steps: int, num_members: int, batch_size: int
):
    """Minibatches for G = num_steps gradient steps: leaves (num_steps, num_members, batch_size, ...).

    Meant to be scanned over (``lax.scan(update, carry, batch)``, brax-style) so that G
    updates per collect step cost one gather. Step g uses
    ``buffer_sample_members(state, split(key, num_steps)[g], ...)``.
    """
    keys = jax.random.split(key, int(num_steps))
    idx = jax.vmap(
        lambda kg: jax.vmap(lambda k: _indices(state, k, (int(batch_size),)))(
            jax.random.split(kg, int(num_members))
        )
    )(keys)
    return _gather(state, idx)
