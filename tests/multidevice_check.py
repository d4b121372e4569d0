"""Run under XLA_FLAGS=--xla_force_host_platform_device_count=4 (tests/test_multidevice.py):
train the same runs on 1 and on 4 (simulated) devices and print the largest difference."""

import dataclasses
import json
import sys
import tempfile

import jax
import numpy as np

from hybrid_lmc_jax.agents import SACConfig
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.robot import SimOptions
from hybrid_lmc_jax.training import loop
from hybrid_lmc_jax.training.trainer import TrainConfig

# the wip plant (the robot as its own reduced-order model): what is checked here is the
# layout on the devices, not the plant, and its programs trace and compile in about 3/4
# of the satyrr plant's time (six trainings' programs are most of this check)
WIP = SimOptions(plant="wip")
CFG = TrainConfig(
    method="hybrid_lmc", env=EnvConfig(task="balance", episode_time=1.0, sim=WIP), num_envs=4,
    members=2, total_steps=4 * 2 * 2 * 3, collect_steps=2, grad_steps=2, batch_size=16,
    buffer_size=2_000, warmup_steps=8, iters_per_chunk=2, eval_trials=2,
    checkpoint_every=100, sac=SACConfig(hidden=(16, 16)))


FINAL_BUFFER_SPECS = {}  # (devices, layout) -> PartitionSpecs of the replay data's leaves


def final(cfg, seeds, devices, layout="auto"):
    runs = loop.make_runs(cfg, seeds)
    with tempfile.TemporaryDirectory() as d:
        res = loop.train_loop(cfg, runs, d, progress=False, log=lambda s: None,
                              devices=devices, layout=layout)
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(res.state.agent)]
    placed = {tuple(x.sharding.spec) for x in jax.tree_util.tree_leaves(res.state.agent)}
    slots = {tuple(x.sharding.spec) for x in jax.tree_util.tree_leaves(res.state.buffer.data)}
    FINAL_BUFFER_SPECS[devices, layout] = sorted(slots, key=str)
    return leaves, res.program.devices, [r["eval_return"] for r in res.records], placed


def diff(a, b):
    return max(float(np.max(np.abs(x - y))) for x, y in zip(a, b, strict=True))


def main():
    assert len(jax.devices()) == 4, jax.devices()
    out = {}
    one, d1, ev1, _ = final(CFG, 1, 1)  # the reference: seed 0 on one device
    four, d4, ev4, _ = final(CFG, 1, 4)  # its envs, replay data and minibatches split
    out["envs_split"] = {"max_param_diff": diff(one, four), "devices": [d1, d4],
                         "eval_diff": float(np.max(np.abs(np.subtract(ev1, ev4)))),
                         "buffer_specs": FINAL_BUFFER_SPECS[4, "auto"]}
    runs, d4r, evr, _ = final(CFG, 4, 4)  # 4 seeds, one a device; run 0 is seed 0
    out["runs_split"] = {"max_param_diff": diff(one, [x[0] for x in runs]),
                         "devices": [d1, d4r], "eval_diff": float(abs(ev1[-1] - evr[-4]))}
    # the M = 2 members of seed 0 on 2 devices, one member each (envs split too)
    two, d2, ev2, placed = final(CFG, 1, 2, layout="members")
    out["members_split"] = {"max_param_diff": diff(one, two), "devices": [d1, d2],
                            "eval_diff": float(np.max(np.abs(np.subtract(ev1, ev2)))),
                            "agent_specs": sorted(placed, key=str)}
    out["eval_in_chunk"] = lanes_check(ev1)
    out["sweep_rmse_diff"] = sweep_check()
    print(json.dumps(out))



def lanes_check(ev1):
    """The evaluation lanes (eval_in_chunk) with the envs split on 4 devices and the
    members on 2: every chunk's evaluation, as the 1-device evaluations after chunks."""
    on = dataclasses.replace(CFG, eval_in_chunk=True)
    out = {}
    for name, devices, layout in (("envs", 4, "auto"), ("members", 2, "members")):
        _, d, ev, _ = final(on, 1, devices, layout)
        out[name] = {"devices": d, "evals": len(ev),
                     "eval_diff": float(np.max(np.abs(np.subtract(ev1, ev))))}
    return out


def sweep_check():
    """A sweep on 4 devices equals the 1-device sweep (6 points x 3 trials = 18 robots,
    padded to 20)."""
    from hybrid_lmc_jax.evaluation.rollout import lqr_policy
    from hybrid_lmc_jax.evaluation.sweep import grid, run_sweep

    cfg = EnvConfig(task="velocity", episode_time=1.0, sim=WIP)
    points = grid((4.05, 8.0, 12.0), (1.0, 1.3), (1.0,), (0.0,), (0.01,))
    one = run_sweep(cfg, lqr_policy, None, points, trials=3, devices=1)
    four = run_sweep(cfg, lqr_policy, None, points, trials=3, devices=4)
    return float(np.max(np.abs(one.metrics.rmse - four.metrics.rmse)))


if __name__ == "__main__":
    sys.exit(main())
