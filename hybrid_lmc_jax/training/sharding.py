"""Devices and the layout of a training's state on them: ``single``, ``runs``, ``envs`` or
``members`` (:func:`layout_of`, :func:`state_sharding`)."""

from __future__ import annotations

import jax
import numpy as np

from hybrid_lmc_jax.training.trainer import TrainState


def resolve_devices(devices: int | None) -> int:
    n = len(jax.devices())
    if devices is None:
        return n
    if not 1 <= devices <= n:
        raise ValueError(f"--devices {devices}: this machine has {n} device(s)")
    return int(devices)


LAYOUTS = ("auto", "runs", "envs", "members")


def layout_of(n_dev: int, n_runs: int, num_envs: int, members: int = 1,
              layout: str = "auto") -> str:
    """``single`` (one device), ``runs`` (runs split across devices), ``envs`` (each
    run's envs and minibatches split across devices) or ``members`` (each run's ensemble
    members split across devices); ``auto`` picks runs, else envs. See
    :func:`state_sharding`. ValueError (one line) when ``n_dev`` does not divide the axis."""
    if layout not in LAYOUTS + ("single",):
        raise ValueError(f"--layout {layout!r}: choose one of {', '.join(LAYOUTS)}")
    if n_dev == 1:
        return "single"
    sizes = {"runs": ("runs", n_runs), "envs": ("envs per run", num_envs),
             "members": ("ensemble members", members)}
    if layout == "auto":
        if n_runs % n_dev == 0:
            return "runs"
        if num_envs % n_dev:
            raise ValueError(f"--devices {n_dev} must divide the number of runs ({n_runs}) "
                             f"or of envs per run ({num_envs})")
        return "envs"
    what, n = sizes[layout]
    if n % n_dev:
        raise ValueError(f"--layout {layout}: --devices {n_dev} must divide the number of "
                         f"{what} ({n})")
    return layout


def _mesh(n_dev: int):
    return jax.sharding.Mesh(np.asarray(jax.devices()[:n_dev]), ("d",))


def state_sharding(shapes: TrainState, n_dev: int, n_runs: int, num_envs: int,
                   members: int = 1, layout: str = "auto"):
    """How a TrainState (batched over runs) is laid out on ``n_dev`` devices.

    Runs (seeds x cases x tasks) are independent: when ``n_dev`` divides their number,
    each device trains its share of runs and no data crosses devices. Otherwise the envs
    of every run are split along the env axis (``n_dev`` must divide ``num_envs``), the
    replay buffer's slots too when ``n_dev`` divides its capacity (each device holds
    1/n_dev of the replay data), and everything else is replicated; XLA's partitioner
    inserts the collectives where sampling and the updates need data from every device,
    so the same global batch gives the same result on 1 or N devices (up to float
    reassociation).

    ``members`` (asked for, never automatic) places each run's ensemble members on
    different devices: every agent leaf with the member axis (parameters, optimizer
    states, temperatures) is split along it, so each device updates its members on their
    own minibatches; envs (when ``n_dev`` divides them) and the replay buffer are split
    as in ``envs``. The fusion of eqs. (3)-(5) needs every member's output, and XLA
    gathers it across devices.
    """
    layout = layout_of(n_dev, n_runs, num_envs, members, layout)
    mesh = _mesh(n_dev)
    P = jax.sharding.PartitionSpec

    def named(spec):
        return jax.sharding.NamedSharding(mesh, spec)

    if layout in ("single", "runs"):
        return jax.tree_util.tree_map(lambda _: named(P("d") if n_dev > 1 else P()), shapes)
    rep = jax.tree_util.tree_map(lambda _: named(P()), shapes)
    per_env = named(P(None, "d"))
    if layout == "members" and num_envs % n_dev:
        per_env = named(P())

    def per_member(leaf):
        on_axis = leaf.ndim >= 2 and leaf.shape[1] == members
        return named(P(None, "d") if on_axis else P())

    agent = (jax.tree_util.tree_map(per_member, shapes.agent) if layout == "members"
             else rep.agent)
    capacity = shapes.buffer.capacity_of_runs
    per_slot = named(P(None, "d") if capacity % n_dev == 0 else P())
    buffer = rep.buffer.replace(data=jax.tree_util.tree_map(lambda _: per_slot,
                                                            shapes.buffer.data))
    return rep.replace(
        agent=agent, buffer=buffer,
        env_state=jax.tree_util.tree_map(lambda _: per_env, shapes.env_state),
        ep_return=per_env, ep_length=per_env)


def minibatch_sharding(layout: str, n_dev: int, batch_size: int):
    """Sharding of the sampled minibatches (G, M, B, ...): along B when the envs are split
    (data parallelism), along M when the members are; None otherwise."""
    P = jax.sharding.PartitionSpec
    if layout == "envs" and batch_size % n_dev == 0:
        return jax.sharding.NamedSharding(_mesh(n_dev), P(None, None, "d"))
    if layout == "members":
        return jax.sharding.NamedSharding(_mesh(n_dev), P(None, "d"))
    return None
