"""The runs of a training: seeds x physical cases x tasks x methods x observation masks,
trained together as one vmapped program (:mod:`hybrid_lmc_jax.training.program`)."""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax.numpy as jnp

from hybrid_lmc_jax.methods import get_method
from hybrid_lmc_jax.robot import PhysicalParams
from hybrid_lmc_jax.training.trainer import TrainConfig, phys_range


class Run(NamedTuple):
    """One run of a batched program: a seed, a physical case (or range), a task and a
    method. Methods that act and learn alike (sac and sac_lqr, ddpg and ddpg_lqr, bcf and
    hybrid_lmc) differ only in whether the LQR torque is executed, which is data, so
    they share one program; the task is data too (an index into ``cfg.env.tasks``)."""

    name: str
    seed: int
    phys_lo: tuple[float, ...]  # over robot.params.AXES
    phys_hi: tuple[float, ...]
    task: str = ""  # "" -> cfg.env.task
    method: str = ""  # "" -> cfg.method
    obs_mask: str = ""  # "" -> cfg.env.obs_mask (one of cfg.env.obs_masks when given)


def make_runs(cfg: TrainConfig, seeds: int = 1,
              cases: list[tuple[str, PhysicalParams]] | None = None,
              tasks: tuple[str, ...] = (), methods: tuple[str, ...] = (),
              masks: tuple[str, ...] = ()) -> list[Run]:
    """Runs for ``seeds`` seeds (cfg.seed, cfg.seed+1, ...) x ``cases`` (default: the
    config's own case or randomization range) x ``tasks`` x ``methods`` (defaults: the
    config's)."""
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    if cases:
        grid = [(n, p.as_tuple(), p.as_tuple()) for n, p in cases]
    else:
        lo, hi = phys_range(cfg)
        grid = [("", tuple(map(float, lo)), tuple(map(float, hi)))]
    runs = []
    for method, task, mask in itertools.product(methods or ("",), tasks or ("",),
                                                masks or ("",)):
        for name, lo, hi in grid:
            for s in range(seeds):
                seed = cfg.seed + s
                parts = (method, task, mask, name, f"seed{seed}" if seeds > 1 else "")
                label = "_".join(x for x in parts if x) or "run"
                runs.append(Run(label, seed, lo, hi, task or cfg.env.task,
                                method or cfg.method, mask or cfg.env.obs_mask))
    return runs


def check_runs(cfg: TrainConfig, runs: list[Run]) -> None:
    """Every run's method must share the program's learner and fusion; its task must be
    one of the env's tasks."""
    base = get_method(cfg.method)
    tasks = cfg.env.tasks or (cfg.env.task,)
    for r in runs:
        m = get_method(r.method or cfg.method)
        if (m.learner, m.fusion) != (base.learner, base.fusion):
            raise ValueError(f"run {r.name}: method {m.name} cannot share a program with "
                             f"{base.name} (different learner or fusion)")
        if (r.task or cfg.env.task) not in tasks:
            raise ValueError(f"run {r.name}: task {r.task!r} is not one of the env's tasks "
                             f"{tasks}")
        masks = cfg.env.obs_masks or (cfg.env.obs_mask,)
        if (r.obs_mask or cfg.env.obs_mask) not in masks:
            raise ValueError(f"run {r.name}: observation mask {r.obs_mask!r} is not one of "
                             f"the env's {masks}")


def run_arrays(cfg: TrainConfig, runs: list[Run]):
    """(task_id (R,), lqr_on (R,), mask_id (R,)) of the runs."""
    tasks = cfg.env.tasks or (cfg.env.task,)
    masks = cfg.env.obs_masks or (cfg.env.obs_mask,)
    task_id = [tasks.index(r.task or cfg.env.task) for r in runs]
    lqr_on = [float(get_method(r.method or cfg.method).lqr_in_loop) for r in runs]
    mask_id = [masks.index(r.obs_mask or cfg.env.obs_mask) for r in runs]
    return (jnp.asarray(task_id, jnp.int32), jnp.asarray(lqr_on, jnp.float32),
            jnp.asarray(mask_id, jnp.int32))
