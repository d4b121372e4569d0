"""Several hosts: join a multi-process JAX job before anything touches a device.

``jax.distributed.initialize()`` reads the coordinator address, the number of processes
and this process's id from the cluster (SLURM, Open MPI, Cloud TPU) or from
``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``; afterwards
``jax.devices()`` lists every host's devices and the same jitted program (see
``training.sharding.state_sharding``) spans them. Every process runs the same command; only
the primary one (process 0) writes files.

Status: exercised on one host only (this project has had no multi-host machine); the
single-host multi-device path is tested on simulated CPU devices.
"""

from __future__ import annotations

import jax
import numpy as np


def initialize() -> None:
    jax.distributed.initialize()


def is_primary() -> bool:
    return jax.process_index() == 0


def host_value(tree):
    """A (possibly multi-host sharded) pytree as host numpy arrays, on every process."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree))
