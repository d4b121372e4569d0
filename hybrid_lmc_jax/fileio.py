"""Atomic file writes and JSON values: the project's one IO module.

Every file the project writes (checkpoints, JSON, CSV, npz exports, PNG, results
markdown) goes through :func:`atomic_writer` / :func:`atomic_write_bytes` /
:func:`atomic_write_text`: the data goes to a temporary file in the destination's
directory, is flushed and fsync'ed, and only then ``os.replace``'d onto the final name
(then the directory is fsync'ed). A crash or an exception leaves either the previous file
or the new one, never a half-written one, and removes the temporary file.

JSON values: :func:`to_jsonable` (numpy/jax values, dataclasses, enums, paths; non-finite
floats kept) and :func:`clean_json` (plain values only, non-finite floats as None: what
``hlmc bench`` and the experiment scripts write with ``allow_nan=False``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import io
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from typing import Any

import jax
import numpy as np

# ----------------------------------------------------------------------------- atomic writes


def _umask() -> int:
    """The process umask (read without changing it for longer than a call)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(directory: str) -> None:
    """fsync a directory so a rename in it survives a power cut (best effort)."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _open_temp(path: str) -> tuple[int, str]:
    """A temp file beside `path` (hidden, ``.tmp`` suffix); one-line OSError if impossible."""
    directory = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(directory, exist_ok=True)
        return tempfile.mkstemp(dir=directory, prefix=f".{os.path.basename(path)}.", suffix=".tmp")
    except OSError as e:
        raise OSError(
            e.errno, f"cannot write {path}: directory {directory} is not writable ({e.strerror})"
        ) from None


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike) -> Iterator[io.BufferedWriter]:
    """Context manager yielding a binary file; on clean exit it atomically becomes `path`.

    On an exception inside the block (or a failed fsync/replace) the temporary file is
    removed, the exception propagates and any previous file at `path` is untouched.
    """
    path = os.fspath(path)
    fd, tmp = _open_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(os.path.dirname(os.path.abspath(path)))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> str:
    """Write `data` to `path` atomically (temp file, fsync, os.replace); returns the path."""
    with atomic_writer(path) as f:
        f.write(data)
    return os.fspath(path)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> str:
    """Write `text` to `path` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


# ------------------------------------------------------------------------------ JSON values


def to_jsonable(x: Any) -> Any:
    """Plain JSON types from numpy/jax scalars and arrays, dataclasses, enums, paths, tuples.

    Non-finite floats are kept as float('nan') / inf: callers choose how to write them.
    """
    if isinstance(x, bool | str | type(None)):
        return x
    if isinstance(x, int | float):
        return x
    if isinstance(x, Mapping):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, enum.Enum):
        return to_jsonable(x.value)
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if isinstance(x, np.generic | np.ndarray | jax.Array):
        a = np.asarray(jax.random.key_data(x) if is_prng_key(x) else x)
        return a.item() if a.ndim == 0 else a.tolist()
    if hasattr(x, "_asdict"):
        return to_jsonable(x._asdict())
    if isinstance(x, list | tuple | set | frozenset):
        return [to_jsonable(v) for v in x]
    return str(x)


def clean_json(x):
    """Plain JSON values; non-finite floats become None (anything else unknown: its str)."""
    if isinstance(x, dict):
        return {str(k): clean_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [clean_json(v) for v in x]
    if isinstance(x, bool | str) or x is None:
        return x
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, np.ndarray):
        return clean_json(x.tolist())
    if isinstance(x, int):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return str(x)


def is_prng_key(x) -> bool:
    """A new-style typed PRNG key array (or its ShapeDtypeStruct)."""
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
