"""A/B of staggered first episodes (TrainConfig.stagger) for Hybrid LMC on velocity, case 1.

Both arms use the same config (the `fast` preset with the overrides below) and seed; only
``stagger`` differs. With fewer ticks per env than one episode, the arm without stagger
never trains on the end of the episode, while the evaluation runs the whole episode.

    python experiments/stagger_ab.py --arm on  &    # the two arms can run in parallel
    python experiments/stagger_ab.py --arm off &
    python experiments/stagger_ab.py --report       # writes stagger_ab.md from both logs
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common as C  # noqa: E402

from hybrid_lmc_jax.envs import EnvConfig  # noqa: E402
from hybrid_lmc_jax.training import loop  # noqa: E402
from hybrid_lmc_jax.training.logs import read_jsonl  # noqa: E402
from hybrid_lmc_jax.training.presets import preset  # noqa: E402

ARMS = {"on": True, "off": False}


def config(envs: int, ticks: int, stagger: bool):
    return preset("fast", method="hybrid_lmc", env=EnvConfig(task="velocity"),
                  num_envs=envs, collect_steps=1, grad_steps=16, batch_size=256,
                  total_steps=envs * ticks, warmup_steps=2000, iters_per_chunk=100,
                  eval_trials=8, stagger=stagger, checkpoint_every=100)


def lqr_rmse(envs: int, ticks: int) -> float:
    """The LQR's position RMSE on the arms' own evaluation (same trials and keys)."""
    from hybrid_lmc_jax.bench import lqr_evaluation

    return float(lqr_evaluation(config(envs, ticks, True))["eval_rmse_position"])


def report(work: str, out_dir: str, lqr: float) -> str:
    curves = {arm: read_jsonl(os.path.join(work, arm, "metrics.jsonl")) for arm in ARMS}
    cfg = json.load(open(os.path.join(work, "on", "config.json")))["train_config"]
    lines = ["# Staggered first episodes: A/B (Hybrid LMC, velocity, case 1)\n",
             f"- commit: {C.git_commit()}",
             f"- config: {cfg['num_envs']} envs x {cfg['total_steps'] // cfg['num_envs']} "
             f"ticks each (an episode is 1,000), 16 gradient steps of batch 256 per tick, "
             f"M = 10, seed {cfg['seed']}, evaluation: {cfg['eval_trials']} trials of the "
             f"whole 10 s episode after every chunk of 100 ticks",
             f"- the LQR alone on the same evaluation: {lqr:.4f} m",
             "- one seed per arm: a first look, not a result\n",
             "| env steps | position RMSE, stagger on (m) | stagger off (m) | return on | "
             "return off |", "|---|---|---|---|---|"]
    for a, b in zip(curves["on"], curves["off"], strict=False):
        lines.append(f"| {int(a['env_steps']):,} | {a['eval_rmse_position']:.4f} | "
                     f"{b['eval_rmse_position']:.4f} | {a['eval_return']:.1f} | "
                     f"{b['eval_return']:.1f} |")
    md = os.path.join(out_dir, "stagger_ab.md")
    discussion = C.keep_section(md, "Discussion", "(to be written)\n")
    return C.write(out_dir, "stagger_ab.md", "\n".join(lines) + "\n\n## Discussion\n\n"
                   + discussion)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--arm", choices=sorted(ARMS), help="train one arm")
    g.add_argument("--report", action="store_true", help="write stagger_ab.md")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--ticks", type=int, default=500, help="ticks per env")
    p.add_argument("--work-dir", default="/tmp/stagger_ab")
    p.add_argument("--out-dir", default=os.path.join(C.ROOT, "experiments", "results"))
    a = p.parse_args(argv)
    if a.report:
        missing = [arm for arm in ARMS
                   if not os.path.isfile(os.path.join(a.work_dir, arm, "metrics.jsonl"))]
        if missing:
            print(f"stagger_ab.py: error: no metrics.jsonl of arm(s) {', '.join(missing)} in "
                  f"{a.work_dir}: run --arm first", file=sys.stderr)
            return 2
        print(f"wrote {report(a.work_dir, a.out_dir, lqr_rmse(a.envs, a.ticks))}")
        return 0
    cfg = config(a.envs, a.ticks, ARMS[a.arm])
    try:
        loop.train_loop(cfg, loop.make_runs(cfg), os.path.join(a.work_dir, a.arm))
    except FileExistsError as e:
        print(f"stagger_ab.py: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
