"""Checkpoints: bitwise round trips, atomic writes under a simulated crash, corruption, manager."""

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from hybrid_lmc_jax.training import (
    CheckpointManager,
    atomic_write_bytes,
    atomic_write_text,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from hybrid_lmc_jax.training import checkpoint as ckpt_mod


class Opt(NamedTuple):
    count: jax.Array
    mu: dict


@struct.dataclass
class State:
    params: dict
    opt: Opt
    key: jax.Array
    step: int
    alpha: float
    buffer: dict


def make_state(seed: int) -> State:
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((3, 4)).astype(np.float32)
    w[0, 0] = np.float32(1e-40)  # a subnormal: survives only a bitwise round trip
    return State(
        params={
            "actor": {"w": jnp.asarray(w), "b": jnp.asarray(rng.standard_normal(4), jnp.float32)}
        },
        opt=Opt(count=jnp.int32(seed + 7), mu={"mask": jnp.asarray(rng.random(5) > 0.5)}),
        key=jax.random.split(jax.random.key(seed), 10),  # typed keys, one per member
        step=seed * 1000 + 3,
        alpha=0.1 * seed + 0.05,
        buffer={
            "obs": jnp.full((6, 2), float(seed), jnp.float32),
            "ids": np.arange(6, dtype=np.int32) + seed,
        },
    )


def assert_bitwise_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert type(x) is type(y) or (isinstance(x, jax.Array) and isinstance(y, jax.Array))
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            assert y.dtype == x.dtype
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def test_round_trip_bitwise(tmp_path):
    state = make_state(1)
    path = save_checkpoint(
        tmp_path / "a.npz", state, {"config": {"envs": 4096, "lr": 3e-4}, "note": np.float32(2.5)}
    )
    restored, meta = load_checkpoint(path, make_state(2))  # like_tree with other values
    assert_bitwise_equal(restored, state)
    assert meta == {"config": {"envs": 4096, "lr": 3e-4}, "note": 2.5}
    assert isinstance(restored.step, int) and isinstance(restored.alpha, float)
    # the restored keys are usable keys of the same implementation
    np.testing.assert_array_equal(
        jax.random.key_data(jax.random.fold_in(restored.key[3], 1)),
        jax.random.key_data(jax.random.fold_in(state.key[3], 1)),
    )
    # plain numpy can read the file without pickles
    with np.load(path, allow_pickle=False) as z:
        assert "tree.params['actor']['w']" in z.files and z["tree.key"].dtype == np.uint32


def test_round_trip_from_eval_shape_and_bfloat16(tmp_path):
    tree = {"h": jnp.arange(4, dtype=jnp.bfloat16) / 3, "k": jax.random.key(5), "n": jnp.int32(9)}
    path = save_checkpoint(tmp_path / "b.npz", tree)
    restored, meta = load_checkpoint(path, jax.eval_shape(lambda: tree))
    assert meta == {} and restored["h"].dtype == jnp.bfloat16
    assert np.asarray(restored["h"]).tobytes() == np.asarray(tree["h"]).tobytes()
    assert jax.random.key_data(restored["k"]).tolist() == jax.random.key_data(tree["k"]).tolist()


def test_crash_during_write_keeps_previous(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.npz"
    save_checkpoint(path, make_state(1), {"v": 1})
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(ckpt_mod.os, "replace", boom)
    with pytest.raises(OSError, match="simulated"):
        save_checkpoint(path, make_state(2), {"v": 2})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["ckpt.npz"]  # the temp file was removed
    monkeypatch.undo()
    _, meta = load_checkpoint(path, make_state(3))
    assert meta == {"v": 1}


def test_crash_in_serializer_keeps_previous(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.npz"
    save_checkpoint(path, make_state(1), {"v": 1})
    before = path.read_bytes()

    def half_write(f, **arrays):
        f.write(b"PK\x03\x04 partial")  # some bytes reach the temp file, then the crash
        raise KeyboardInterrupt

    monkeypatch.setattr(ckpt_mod.np, "savez", half_write)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, make_state(2))
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["ckpt.npz"]


def test_atomic_text_and_unwritable_dir(tmp_path):
    p = tmp_path / "sub" / "x.json"
    atomic_write_text(p, '{"a": 1}')
    atomic_write_bytes(p, b'{"a": 2}')
    assert p.read_text() == '{"a": 2}' and os.listdir(p.parent) == ["x.json"]
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OSError, match="cannot write") as info:
        atomic_write_text(blocker / "y.txt", "z")  # parent is a file: cannot be a directory
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("cut", [0.5, 0.9, 0.0])
def test_corrupted_file_one_line_error(tmp_path, cut):
    path = tmp_path / "c.npz"
    save_checkpoint(path, make_state(1))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(ValueError, match="truncated or corrupted") as info:
        load_checkpoint(path, make_state(1))
    assert "\n" not in str(info.value)


def test_flipped_byte_and_missing_file(tmp_path):
    path = tmp_path / "d.npz"
    save_checkpoint(path, {"w": jnp.arange(1000, dtype=jnp.float32)})
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the array's data: zip CRC catches it
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupted"):
        load_checkpoint(path, {"w": jnp.zeros(1000, jnp.float32)})
    with pytest.raises(ValueError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.npz", {"w": 0})


def test_mismatch_names_the_key(tmp_path):
    path = save_checkpoint(tmp_path / "e.npz", make_state(1))
    like = make_state(1)
    wrong_shape = like.replace(params={"actor": {**like.params["actor"], "w": jnp.zeros((4, 4))}})
    with pytest.raises(ValueError, match=r"tree\.params\['actor'\]\['w'\].*float32\[3,4\]") as info:
        load_checkpoint(path, wrong_shape)
    assert "\n" not in str(info.value)
    wrong_dtype = like.replace(opt=like.opt._replace(count=jnp.float32(0)))
    with pytest.raises(ValueError, match=r"tree\.opt\.count.*int32"):
        load_checkpoint(path, wrong_dtype)
    extra = like.replace(params={"actor": like.params["actor"], "critic": jnp.zeros(2)})
    with pytest.raises(ValueError, match=r"key tree\.params\['critic'\] is missing"):
        load_checkpoint(path, extra)
    with pytest.raises(ValueError, match=r"unexpected key tree\.params\['actor'\]\['b'\]"):
        load_checkpoint(path, like.replace(params={"actor": {"w": like.params["actor"]["w"]}}))


def test_exclude_buffer(tmp_path):
    state = make_state(1)
    path = save_checkpoint(tmp_path / "f.npz", state, exclude=("buffer",))
    with np.load(path) as z:
        assert not any("buffer" in k for k in z.files)
    like = make_state(2)
    restored, _ = load_checkpoint(path, like)  # exclusion recorded in the file
    assert_bitwise_equal(restored.replace(buffer=None), state.replace(buffer=None))
    assert restored.buffer is like.buffer  # kept from like_tree
    # a full checkpoint loaded with an explicit exclude also keeps like_tree's part
    full = save_checkpoint(tmp_path / "g.npz", state)
    restored, _ = load_checkpoint(full, like, exclude=("buffer",))
    assert restored.buffer is like.buffer and restored.step == state.step
    with pytest.raises(ValueError, match="cannot exclude 'bufer'"):
        save_checkpoint(tmp_path / "h.npz", state, exclude=("bufer",))


def test_manager_keeps_last_three(tmp_path):
    mgr = CheckpointManager(tmp_path / "run", keep=3, exclude=("buffer",))
    assert mgr.latest() is None and mgr.restore(make_state(0)) is None
    for step in (10, 20, 30, 40, 50):
        mgr.save(step, make_state(step), {"config": {"seed": 0}})
    assert mgr.steps() == [30, 40, 50]
    assert sorted(os.listdir(tmp_path / "run")) == [f"ckpt_{s:010d}.npz" for s in (30, 40, 50)]
    assert latest_checkpoint(tmp_path / "run") == mgr.latest() == mgr.path(50)
    restored, meta = mgr.restore(make_state(0))
    assert meta == {"config": {"seed": 0}, "step": 50}
    assert restored.step == make_state(50).step
    (tmp_path / "run" / ".ckpt_0000000060.npz.abc.tmp").write_bytes(b"junk")  # a dead temp file
    assert mgr.latest() == mgr.path(50)
