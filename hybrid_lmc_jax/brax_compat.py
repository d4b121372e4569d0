"""The one place that adapts brax's trainers to the installed jax.

brax 0.14's SAC/PPO trainers call ``jax.device_put_replicated``, which jax 0.10 removed
(google/brax issue #671, open). :func:`ensure_brax_trainers_run` installs jax's documented
drop-in replacement (https://docs.jax.dev/en/latest/migrate_pmap.html) when the function is
missing; with an older jax it does nothing. Call it before ``brax.training.agents.*.train``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _device_put_replicated(x, devices):
    """Drop-in replacement for jax.device_put_replicated (jax's migration guide)."""
    mesh = jax.sharding.Mesh(np.array(devices), ("x",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("x"))
    return jax.tree_util.tree_map(
        lambda y: jax.device_put(jnp.stack([y] * len(devices)), sharding), x)


def ensure_brax_trainers_run() -> None:
    try:
        jax.device_put_replicated  # noqa: B018
    except AttributeError:
        jax.device_put_replicated = _device_put_replicated
