"""Training: device replay buffer, memory checks, atomic checkpoints, logs and progress.

The atomic writes and :func:`to_jsonable` live in :mod:`hybrid_lmc_jax.fileio` and are
re-exported here."""

from hybrid_lmc_jax.fileio import atomic_write_bytes, atomic_write_text, atomic_writer, to_jsonable
from hybrid_lmc_jax.training.buffer import (
    DEFAULT_CAPACITY,
    BufferState,
    Transition,
    buffer_init,
    buffer_insert,
    buffer_sample,
    buffer_sample_many,
    buffer_sample_members,
)
from hybrid_lmc_jax.training.checkpoint import (
    CheckpointManager,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from hybrid_lmc_jax.training.curves import plot_learning_curve
from hybrid_lmc_jax.training.logs import (
    JsonlLogger,
    Progress,
    TensorBoardLogger,
    json_record,
    read_jsonl,
)
from hybrid_lmc_jax.training.memory import (
    DoesNotFit,
    buffer_bytes,
    check_fits,
    device_memory_bytes,
    format_bytes,
    tree_bytes,
)

__all__ = [
    "DEFAULT_CAPACITY", "BufferState", "CheckpointManager", "DoesNotFit", "JsonlLogger",
    "Progress", "TensorBoardLogger", "Transition", "atomic_write_bytes", "atomic_write_text",
    "atomic_writer", "buffer_bytes", "buffer_init", "buffer_insert", "buffer_sample",
    "buffer_sample_many", "buffer_sample_members", "check_fits", "device_memory_bytes",
    "format_bytes", "json_record", "latest_checkpoint", "load_checkpoint",
    "plot_learning_curve", "read_jsonl", "save_checkpoint", "to_jsonable", "tree_bytes",
]
