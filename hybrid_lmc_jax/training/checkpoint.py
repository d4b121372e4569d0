"""Whole-training-state checkpoints of arbitrary pytrees, written atomically
(:func:`hybrid_lmc_jax.fileio.atomic_writer`).

Checkpoint format (``.npz``, readable with ``numpy.load(path, allow_pickle=False)``):

- one entry per leaf, named ``"tree" + jax.tree_util.keystr(path)``, e.g.
  ``tree.actor.params['Dense_0']['kernel']``; typed PRNG keys are stored as their
  ``jax.random.key_data`` (uint32) and rebuilt with ``jax.random.wrap_key_data`` using the
  key implementation of the `like_tree` leaf; bfloat16 and other ml_dtypes are stored as
  same-width unsigned integers and viewed back;
- ``__metadata__``: UTF-8 JSON (as uint8) with the format tag, the user metadata (the
  :class:`CheckpointManager` puts ``step`` in it), the excluded top-level names and each
  leaf's dtype.

Loading needs a `like_tree` of the same structure (e.g. a freshly initialised training
state, or its ``jax.eval_shape``); the result has exactly its structure, dtypes and leaf
kinds (jax arrays on the like leaf's sharding, numpy arrays, Python scalars).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import pathlib
import re
import zipfile
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax.fileio import atomic_writer, to_jsonable
from hybrid_lmc_jax.fileio import is_prng_key as _is_key

FORMAT = "hybrid_lmc_jax.checkpoint/1"
_META = "__metadata__"
_PREFIX = "tree"
_CKPT_RE = re.compile(r"^ckpt_(\d+)\.npz$")


# ---------------------------------------------------------------------------- tree handling


def _top_get(tree, name: str):
    """Top-level child `name` of a dict, NamedTuple or dataclass."""
    if isinstance(tree, Mapping):
        return tree[name]
    return getattr(tree, name)


def _top_set(tree, name: str, value):
    """Copy of `tree` with top-level child `name` replaced."""
    if isinstance(tree, Mapping):
        return {**tree, name: value}
    if hasattr(tree, "_replace"):
        return tree._replace(**{name: value})
    if hasattr(tree, "replace"):  # flax.struct.dataclass
        return tree.replace(**{name: value})
    return dataclasses.replace(tree, **{name: value})


def _check_exclude(tree, exclude: Sequence[str]) -> tuple[str, ...]:
    """Validate top-level names to exclude; one-line ValueError for unknown ones."""
    exclude = (exclude,) if isinstance(exclude, str) else tuple(exclude)
    for name in exclude:
        has = name in tree if isinstance(tree, Mapping) else hasattr(tree, name)
        if not has:
            raise ValueError(f"cannot exclude {name!r}: no top-level key/attribute of that name")
    return exclude


def _strip(tree, exclude: tuple[str, ...]):
    """`tree` with excluded top-level children replaced by None (no leaves)."""
    for name in exclude:
        tree = _top_set(tree, name, None)
    return tree


def _flat(tree) -> list[tuple[str, Any]]:
    """[(entry name, leaf)] in tree order."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(_PREFIX + jax.tree_util.keystr(p), x) for p, x in leaves]


def _key_impl(x):
    """PRNG implementation of a key array or of a key ShapeDtypeStruct."""
    try:
        return jax.random.key_impl(x)
    except TypeError:  # ShapeDtypeStruct: the dtype carries the implementation
        return x.dtype._impl


def _leaf_dtype(x) -> np.dtype:
    """dtype of a leaf as stored (keys: their key data's)."""
    if _is_key(x):
        return np.dtype(jax.eval_shape(jax.random.key_data, x).dtype)
    return np.dtype(x.dtype) if hasattr(x, "dtype") else np.asarray(x).dtype


def _leaf_shape(x) -> tuple[int, ...]:
    """Shape of a leaf as stored (keys: their key data's)."""
    if _is_key(x):
        return tuple(jax.eval_shape(jax.random.key_data, x).shape)
    return tuple(np.shape(x))


def _to_numpy(x) -> tuple[np.ndarray, str]:
    """(array to store, dtype tag) for one host-side leaf."""
    a = np.asarray(x)
    tag = str(a.dtype)
    if a.dtype.kind == "V" or type(a.dtype).__module__.startswith("ml_dtypes"):
        a = a.view(np.dtype(f"u{a.dtype.itemsize}"))
    return a, tag


# ------------------------------------------------------------------------------------- save


def _serialize(tree, metadata: dict | None, exclude: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Entries of the npz file: leaves by path name plus the JSON metadata."""
    flat = _flat(_strip(tree, exclude))
    host = jax.device_get([jax.random.key_data(x) if _is_key(x) else x for _, x in flat])
    arrays, dtypes = {}, {}
    for (name, x), h in zip(flat, host, strict=True):
        arrays[name], dtypes[name] = _to_numpy(h)
        if _is_key(x):
            dtypes[name] = f"key:{x.dtype}"
    meta = {
        "format": FORMAT,
        "metadata": to_jsonable(metadata or {}),
        "exclude": list(exclude),
        "dtypes": dtypes,
    }
    arrays[_META] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    return arrays


def save_checkpoint(
    path: str | os.PathLike, tree, metadata: dict | None = None, exclude: Sequence[str] = ()
) -> str:
    """Save `tree` (any pytree) and JSON-able `metadata` atomically to `path` (.npz).

    `exclude` names top-level keys/attributes (e.g. ``("buffer",)``) that are not saved.
    Returns the path. A failure leaves any previous file at `path` intact.
    """
    exclude = _check_exclude(tree, exclude)
    arrays = _serialize(tree, metadata, exclude)
    with atomic_writer(path) as f:
        np.savez(f, **arrays)
    return os.fspath(path)


# ------------------------------------------------------------------------------------- load


def _read(path: str) -> tuple[dict[str, np.ndarray], dict]:
    """All entries and the decoded metadata; one-line ValueError on any corruption."""
    if not os.path.isfile(path):
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(bytes(arrays.pop(_META)).decode())
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError, UnicodeError) as e:
        raise ValueError(
            f"checkpoint {path} is truncated or corrupted ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"checkpoint {path} is not a {FORMAT} file")
    return arrays, meta


def _fmt(dtype, shape) -> str:
    """'float32[256,256]'."""
    return f"{dtype}[{','.join(map(str, shape))}]"


def _check_match(path: str, flat, arrays: dict[str, np.ndarray], tags: dict[str, str]) -> None:
    """One-line ValueError naming the first key whose presence/shape/dtype differs."""
    names = [n for n, _ in flat]
    missing = [n for n in names if n not in arrays]
    if missing:
        raise ValueError(f"checkpoint {path} does not match like_tree: key {missing[0]} is missing")
    extra = sorted(set(arrays) - set(names))
    if extra:
        raise ValueError(f"checkpoint {path} does not match like_tree: unexpected key {extra[0]}")
    for name, like in flat:
        a, tag = arrays[name], tags.get(name, "")
        want_dtype = f"key:{like.dtype}" if _is_key(like) else str(_leaf_dtype(like))
        got_dtype = tag if tag else str(a.dtype)
        if got_dtype != want_dtype or a.shape != _leaf_shape(like):
            raise ValueError(
                f"checkpoint {path} does not match like_tree at key {name}: stored "
                f"{_fmt(got_dtype, a.shape)}, expected {_fmt(want_dtype, _leaf_shape(like))}"
            )


def _restore_leaf(a: np.ndarray, tag: str, like):
    """A stored array back in the kind of `like` (jax array, key, numpy, Python scalar)."""
    if _is_key(like):
        return jax.random.wrap_key_data(jnp.asarray(a), impl=_key_impl(like))
    if not tag.startswith("key:") and str(a.dtype) != tag:
        a = a.view(_leaf_dtype(like))
    if isinstance(like, bool | int | float | complex):
        return type(like)(a.item())
    if isinstance(like, np.ndarray | np.generic):
        return a if isinstance(like, np.ndarray) else a[()]
    sharding = getattr(like, "sharding", None)
    if isinstance(like, jax.Array) and sharding is not None:
        with contextlib.suppress(Exception):  # tracers, deleted/donated buffers
            return jax.device_put(a, sharding)
    return jnp.asarray(a)


def load_checkpoint(path: str | os.PathLike, like_tree, exclude: Sequence[str] | None = None):
    """Load `path` into the structure of `like_tree`: returns (tree, user metadata).

    `exclude` defaults to the names excluded at save time; excluded children keep
    `like_tree`'s values. Raises a one-line ValueError when the file is missing, truncated
    or corrupted, or when its keys, shapes or dtypes differ from `like_tree` (naming the
    first mismatching key).
    """
    path = os.fspath(path)
    arrays, meta = _read(path)
    exclude = _check_exclude(like_tree, meta.get("exclude", []) if exclude is None else exclude)
    stripped = _strip(like_tree, exclude)
    flat = _flat(stripped)
    kept = {n for n, _ in flat}
    for name in {n for n, _ in _flat(like_tree)} - kept:  # saved, but excluded now
        arrays.pop(name, None)
    tags = meta.get("dtypes", {})
    _check_match(path, flat, arrays, tags)
    leaves = [_restore_leaf(arrays[n], tags.get(n, ""), like) for n, like in flat]
    tree = jax.tree.unflatten(jax.tree.structure(stripped), leaves)
    for name in exclude:
        tree = _top_set(tree, name, _top_get(like_tree, name))
    return tree, meta.get("metadata", {})


# ---------------------------------------------------------------------------------- manager


def _steps(directory: str | os.PathLike) -> list[tuple[int, str]]:
    """[(step, path)] of ``ckpt_<step>.npz`` files in `directory`, oldest first."""
    d = pathlib.Path(directory)
    if not d.is_dir():
        return []
    found = [(int(m.group(1)), str(p)) for p in d.iterdir() if (m := _CKPT_RE.match(p.name))]
    return sorted(found)


def latest_checkpoint(directory: str | os.PathLike) -> str | None:
    """Path of the ``ckpt_<step>.npz`` with the highest step in `directory`, or None."""
    found = _steps(directory)
    return found[-1][1] if found else None


class CheckpointManager:
    """Numbered checkpoints ``ckpt_{step:010d}.npz`` in one directory, keeping the last `keep`.

    ``save(step, tree, metadata)`` writes atomically and only then deletes the oldest
    files beyond `keep`; ``restore(like_tree)`` loads the latest one (None if there is
    none; it uses the exclusions recorded in the file). `exclude` (e.g. ``("buffer",)``)
    applies to every save.
    """

    def __init__(self, directory: str | os.PathLike, keep: int = 3, exclude: Sequence[str] = ()):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.directory = os.fspath(directory)
        self.keep = int(keep)
        self.exclude = (exclude,) if isinstance(exclude, str) else tuple(exclude)

    def path(self, step: int) -> str:
        """File name for `step`."""
        return os.path.join(self.directory, f"ckpt_{int(step):010d}.npz")

    def save(self, step: int, tree, metadata: dict | None = None) -> str:
        """Save `tree` at `step` (``metadata['step'] = step``), prune old files; returns the path."""
        meta = {**(metadata or {}), "step": int(step)}
        path = save_checkpoint(self.path(step), tree, meta, exclude=self.exclude)
        for _, old in _steps(self.directory)[: -self.keep]:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(old)
        return path

    def latest(self) -> str | None:
        """Path of the newest checkpoint, or None."""
        return latest_checkpoint(self.directory)

    def steps(self) -> list[int]:
        """Steps of the checkpoints on disk, oldest first."""
        return [s for s, _ in _steps(self.directory)]

    def restore(self, like_tree):
        """(tree, metadata) from the newest checkpoint, or None if there is none."""
        path = self.latest()
        return None if path is None else load_checkpoint(path, like_tree)
