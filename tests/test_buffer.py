"""Replay buffer: circular writes against a numpy reference, sampling, no retrace; memory checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.training import (
    BufferState,
    DoesNotFit,
    Transition,
    buffer_bytes,
    buffer_init,
    buffer_insert,
    buffer_sample,
    buffer_sample_many,
    buffer_sample_members,
    check_fits,
    format_bytes,
    memory,
    tree_bytes,
)

OBS, ACT, CAP = 3, 2, 10
TRACES = {"insert": 0}


def _insert(state, batch):
    TRACES["insert"] += 1  # Python side effect: runs once per trace, not per call
    return buffer_insert(state, batch)


insert = jax.jit(_insert, donate_argnums=0)
sample = jax.jit(buffer_sample, static_argnums=2)
sample_members = jax.jit(buffer_sample_members, static_argnums=(2, 3))
sample_many = jax.jit(buffer_sample_many, static_argnums=(2, 3, 4))


def example(obs_dim=OBS):
    return Transition(
        obs=jnp.zeros(obs_dim),
        action=jnp.zeros(ACT),
        reward=jnp.zeros(()),
        next_obs=jnp.zeros(obs_dim),
        discount=jnp.zeros(()),
    )


def batch_of(ids):
    """Transitions whose every field encodes the integer id, so contents are checkable."""
    ids = np.asarray(ids, np.float32)
    return Transition(
        obs=np.stack([ids, ids + 0.25, ids + 0.5], -1),
        action=np.stack([-ids, -ids - 0.5], -1),
        reward=ids,
        next_obs=np.stack([ids + 1, ids + 1.25, ids + 1.5], -1),
        discount=(ids % 2).astype(np.float32),
    )


class NumpyRing:
    """Reference circular buffer, one transition at a time."""

    def __init__(self, capacity):
        self.ids = np.full(capacity, np.nan)
        self.pos = 0
        self.size = 0

    def insert(self, ids):
        for i in ids:
            self.ids[self.pos] = i
            self.pos = (self.pos + 1) % len(self.ids)
            self.size = min(self.size + 1, len(self.ids))


def check_against(state: BufferState, ref: NumpyRing):
    filled = ~np.isnan(ref.ids)
    expected = batch_of(np.where(filled, ref.ids, 0.0))
    for got, want in zip(jax.tree.leaves(state.data), jax.tree.leaves(expected), strict=True):
        np.testing.assert_array_equal(np.asarray(got)[filled], want[filled])
        np.testing.assert_array_equal(np.asarray(got)[~filled], 0.0)  # never written
    assert int(state.insert_pos) == ref.pos
    assert int(state.size) == ref.size


@pytest.mark.parametrize(
    "sizes",
    [
        [3, 3, 3, 3, 3, 3, 3],  # 3 does not divide 10: wraps mid-batch at 9 -> 2
        [5, 5, 5, 5],  # divides capacity: never needs the scatter path
        [10, 10, 4, 10],  # n == capacity, from position 0 and from position 4
        [7, 1, 9, 2, 10, 6],  # mixed
    ],
)
def test_insert_matches_numpy_ring(sizes):
    state, ref, next_id = buffer_init(example(), CAP), NumpyRing(CAP), 1
    for n in sizes:
        ids = np.arange(next_id, next_id + n)
        next_id += n
        state = insert(state, batch_of(ids))
        ref.insert(ids)
        check_against(state, ref)
    assert ref.size == CAP  # every case wraps at least once


def test_size_saturates_and_int32():
    state = buffer_init(example(), CAP)
    assert state.capacity == CAP and state.size.dtype == jnp.int32
    for k in range(5):
        state = insert(state, batch_of(np.arange(7) + 7 * k))
        assert int(state.size) == min(7 * (k + 1), CAP)
    assert state.insert_pos.dtype == jnp.int32 and state.size.dtype == jnp.int32


def test_no_retrace_on_repeated_insert():
    state = buffer_init(example(), CAP)
    state = insert(state, batch_of(np.arange(4)))
    before = TRACES["insert"]
    for k in range(1, 8):  # crosses the wrap boundary several times: same compiled program
        state = insert(state, batch_of(np.arange(4) + 4 * k))
    assert TRACES["insert"] == before
    assert int(state.size) == CAP


def test_bad_batches_rejected():
    state = buffer_init(example(), CAP)
    with pytest.raises(ValueError, match="capacity"):
        buffer_insert(state, batch_of(np.arange(CAP + 1)))
    bad = batch_of(np.arange(2))._replace(obs=np.zeros((2, OBS + 1), np.float32))
    with pytest.raises(ValueError, match="obs"):
        buffer_insert(state, bad)
    with pytest.raises(ValueError, match="capacity"):
        buffer_init(example(), 0)


def partly_filled(n_filled=6, capacity=50):
    state = buffer_init(example(), capacity)
    return insert(state, batch_of(np.arange(100, 100 + n_filled)))


def test_sample_only_filled_entries():
    state = partly_filled()
    b = sample(state, jax.random.key(0), 512)
    ids = np.asarray(b.reward)
    assert b.obs.shape == (512, OBS) and b.action.shape == (512, ACT) and ids.shape == (512,)
    assert set(ids.tolist()) == set(range(100, 106))  # all filled ones, nothing else (no zeros)
    # each sampled item is one whole inserted transition, not a mix of rows
    want = batch_of(ids)
    for got, w in zip(jax.tree.leaves(b), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(got), w)


def test_member_minibatches_independent():
    state = partly_filled(40)
    b = sample_members(state, jax.random.key(1), 4, 32)
    assert b.obs.shape == (4, 32, OBS) and b.reward.shape == (4, 32)
    ids = np.asarray(b.reward)
    assert np.all((ids >= 100) & (ids < 140))
    for i in range(4):
        for j in range(i + 1, 4):
            assert not np.array_equal(ids[i], ids[j])
    # member m's minibatch is buffer_sample with the m-th split key
    k2 = jax.random.split(jax.random.key(1), 4)[2]
    np.testing.assert_array_equal(ids[2], np.asarray(sample(state, k2, 32).reward))


def test_sample_many_for_scan():
    state = partly_filled(40)
    b = sample_many(state, jax.random.key(2), 3, 4, 16)
    assert b.next_obs.shape == (3, 4, 16, OBS) and b.discount.shape == (3, 4, 16)
    ids = np.asarray(b.reward)
    assert np.all((ids >= 100) & (ids < 140))
    assert len({ids[g].tobytes() for g in range(3)}) == 3  # different per gradient step

    def body(total, mb):
        return total + mb.reward.sum(), mb.reward.mean()

    total, means = jax.lax.scan(body, jnp.float32(0), b)
    np.testing.assert_allclose(float(total), ids.sum(), rtol=1e-6)
    assert means.shape == (3,)


# ------------------------------------------------------------------------------------ memory


def test_buffer_bytes_equals_allocated_nbytes():
    state = buffer_init(example(), CAP)
    allocated = sum(x.nbytes for x in jax.tree.leaves(state))
    assert buffer_bytes(example(), CAP) == allocated == tree_bytes(state)
    # shapes only: ShapeDtypeStructs and eval_shape give the same count
    abstract = jax.eval_shape(lambda: buffer_init(example(), CAP))
    assert tree_bytes(abstract) == allocated
    specs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), example())
    assert buffer_bytes(specs, CAP) == allocated
    # (3 + 2 + 1 + 3 + 1) float32 = 40 bytes per transition, + 2 int32 counters
    assert allocated == CAP * 40 + 8


def test_check_fits_rejects_absurd_buffer_before_allocating():
    specs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), example(15))
    need = buffer_bytes(specs, int(1e12))  # 136 TB, computed from shapes only
    assert need == int(1e12) * (15 + 2 + 1 + 15 + 1) * 4 + 8
    with pytest.raises(DoesNotFit) as info:
        check_fits({"replay buffer": need, "ensemble": 50 * 2**20})
    msg = str(info.value)
    assert "\n" not in msg and "replay buffer" in msg and "--buffer" in msg
    assert isinstance(info.value, MemoryError) and isinstance(info.value, ValueError)


def test_check_fits_passes_small_and_uses_headroom(monkeypatch):
    line = check_fits({"replay buffer": buffer_bytes(example(15), 1000), "ensemble": 1 << 20})
    assert "replay buffer" in line and " of " in line and "cpu:0" in line
    assert check_fits({"x": 79}, available=100).startswith("x 79 B = 79 B of 100 B")
    with pytest.raises(DoesNotFit, match="--envs"):
        check_fits({"envs": 81}, available=100)  # over 80% of 100 B
    monkeypatch.setattr(memory, "device_memory_bytes", lambda device=None: None)
    assert "not checked" in check_fits({"x": 1 << 60})  # unknown memory: report, don't raise


def test_format_bytes():
    assert format_bytes(512) == "512 B"
    assert format_bytes(1536) == "1.50 KiB"
    assert format_bytes(45.6 * 2**20) == "45.6 MiB"
    assert format_bytes(1.23 * 2**30) == "1.23 GiB"
    assert format_bytes(1023.999 * 2**20) == "1.00 GiB"
