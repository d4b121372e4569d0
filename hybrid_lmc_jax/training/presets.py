"""Named training presets.

* ``paper``: the paper's schedule (Training Details; OpenAI Spinning Up's SAC, which the
  paper says it follows): one env, epochs of 4,000 steps, an update phase every 1,000
  steps (1,000 gradient steps of batch 64, Spinning Up's ``update_every`` convention),
  buffer 1e6, 500 epochs (2e6 steps), 1,000 warm-up steps, 256x256 networks, M = 10.
* ``fast`` (default): many envs, bigger batches and fewer, larger updates, for wall-clock
  to a good policy on one GPU; on a CPU the same shape with few envs. The accelerator
  numbers were reasoned from docs/design.md's measured H100 update throughput, then swept on
  an H100 (experiments/fast_preset_sweep.py; six schedules at two commits,
  experiments/results/wip_plant/gpu_h100_full/fast_preset_sweep*.md): G = 32 reached 0.95 x the
  LQR's position RMSE first (0.90-0.92 x in 55 s, against 1.05 x for this G = 16), one
  seed a point. Kept at G = 16: the gap is inside the seed and trial spread, and G = 32
  doubles the update cost of every method, whose model-free baselines need all of
  their 1M steps (the full-size tables were run with these numbers). On a GPU the
  evaluations of 10 chunks run together (``eval_batch``): one evaluation is 1,000
  sequential ticks of a few envs, latency-bound (~3 s against ~1 s of training a chunk
  on the H100); on one H200 a batch of 10 for Table II's 5-run hybrid_lmc group took
  ~5.2 s (gpu_h200/table2_hybrid_lmc_57645cd/; the full table not rerun). The
  ratio of gradient steps to collected transitions (replay ratio) is what governs sample
  efficiency here. The CPU numbers (8 envs, networks of :data:`CPU_HIDDEN`) keep a
  100,000-step run on a 2-core machine within about ten minutes (with 256 x 256 networks
  it took 1,157 s, bench section 7 at 138ebf8). ``make train`` has since used the
  ``paper`` preset with :data:`CPU_HIDDEN` networks for 100,000 env steps instead (the
  Makefile; its policy against this preset's: bench.md's Changes).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax

from hybrid_lmc_jax.agents import SACConfig
from hybrid_lmc_jax.agents.learners import LEARNERS
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.training.trainer import TrainConfig

PRESETS = ("fast", "paper")
_ENV_TUPLES = ("tasks", "obs_masks", "lqr_gains", "reward_k")  # EnvConfig's tuple fields


CPU_HIDDEN = (64, 64)
"""The networks' hidden widths of the ``fast`` preset on a CPU (issue 28 goal 5: ``make
train`` in ten minutes on two cores). Measured on the 2-core CPU, Task 2 case 1, the
satyrr plant, bench section 7 (``make train``): 256 x 256 took ~42 s a 4,000-step chunk
with its evaluation (138ebf8, idle cores), 64 x 64 ~12 s (129dcfd, a test run beside it);
the best and final evaluations of the two were alike (0.96 x / 1.44 x and 0.99 x /
1.28 x the LQR's position RMSE on the training's trials)."""


def _widths(hidden: tuple[int, ...]) -> dict:
    """Every learner's config (the TrainConfig fields named as learners) with these hidden
    widths, the rest its default."""
    return {name: dataclasses.replace(learner.config(), hidden=hidden)
            for name, learner in LEARNERS.items()
            if "hidden" in {f.name for f in dataclasses.fields(learner.config)}}


def on_accelerator() -> bool:
    return jax.default_backend() in ("gpu", "cuda", "rocm", "tpu")


def preset(name: str, **overrides) -> TrainConfig:
    """The TrainConfig of preset ``name`` with ``overrides`` (TrainConfig fields) applied."""
    if name == "paper":
        base = TrainConfig(num_envs=1, collect_steps=1000, grad_steps=1000, batch_size=64,
                           buffer_size=1_000_000, warmup_steps=1000, total_steps=2_000_000,
                           iters_per_chunk=4, eval_every=1, checkpoint_every=5,
                           sac=SACConfig(hidden=(256, 256)))
    elif name == "fast":
        if on_accelerator():
            # env steps are cheap on a GPU and gradient steps are not: 512 envs give 512
            # fresh transitions per iteration, 16 gradient steps of batch 256 a member use
            # each of them 8 times (the paper's schedule: 64 per transition)
            base = TrainConfig(num_envs=512, collect_steps=1, grad_steps=16, batch_size=256,
                               buffer_size=1_000_000, warmup_steps=10_000,
                               total_steps=1_000_000, iters_per_chunk=100, eval_every=1,
                               checkpoint_every=10, eval_batch=10)
        else:
            base = TrainConfig(num_envs=8, collect_steps=4, grad_steps=8, batch_size=128,
                               buffer_size=200_000, warmup_steps=2_000, total_steps=100_000,
                               iters_per_chunk=125, eval_every=1, checkpoint_every=5,
                               **_widths(CPU_HIDDEN))
    else:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return dataclasses.replace(base, **overrides)


def build_config(name: str = "fast", method: str = "hybrid_lmc", *,
                 env: EnvConfig | Mapping[str, Any] | None = None, **fields) -> TrainConfig:
    """The one TrainConfig builder: ``hlmc train`` (``run_train._config``), ``hlmc bench``
    (``bench.plan.train_config``) and the experiment scripts (``common.train_config``)
    each turn their own options into these arguments and call it.

    Preset ``name`` for ``method`` with ``fields`` (other TrainConfig fields) set, on
    ``env``: an EnvConfig, or the keywords of one (its tuple fields given as any
    sequence); default the preset's. A learner's name (``sac``, ``ddpg``: the table of
    agents/learners.py): its config (SACConfig, DDPGConfig), or the fields of the preset's
    to replace (``hidden`` as any sequence of ints). A config TrainConfig or EnvConfig
    rejects raises its ValueError."""
    learners = {key: fields.pop(key) for key in LEARNERS if key in fields}
    if env is not None:
        if not isinstance(env, EnvConfig):
            env = EnvConfig(**{k: tuple(v) if k in _ENV_TUPLES else v for k, v in env.items()})
        fields["env"] = env
    cfg = preset(name, method=method, **fields)
    nested = {}
    for key, given in learners.items():
        if isinstance(given, Mapping):
            kw = dict(given)
            if "hidden" in kw:
                kw["hidden"] = tuple(int(h) for h in kw["hidden"])
            given = dataclasses.replace(getattr(cfg, key), **kw)
        if given is not None:
            nested[key] = given
    return dataclasses.replace(cfg, **nested) if nested else cfg
