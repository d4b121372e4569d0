"""What ``hlmc bench`` runs: the section table, the validated options, the sizes of every
measurement (:class:`Plan`, full or ``--quick``) and the TrainConfig sections 3-6 train."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

from hybrid_lmc_jax.bench.overrides import _SAC_FLOATS, BenchError, parse_train_overrides
from hybrid_lmc_jax.methods import get_method
from hybrid_lmc_jax.robot import SimOptions, get_case
from hybrid_lmc_jax.training.presets import build_config

SCHEMA = "hlmc-bench/1"
SECTIONS: dict[int, tuple[str, str]] = {
    1: ("physics", "Physics and env throughput"),
    2: ("updates", "Ensemble updates"),
    3: ("time_to_target", "Time to target (hybrid_lmc, velocity, case 1)"),
    4: ("peer", "Peer: brax SAC vs our SAC"),
    5: ("memory", "Peak device memory of training"),
    6: ("scaling", "Scaling over devices (--devices N)"),
    7: ("newcomer", "CPU newcomer: `make train` on this machine's CPU"),
}
DEFAULT_OUT = os.path.join("experiments", "results")
DEFAULT_OUT_QUICK = os.path.join("experiments", "results", "quick")
TARGET_RMSE_FACTOR = 0.6  # section 3's target: this x the LQR's position RMSE
SECTIONS_BY_NAME = {name: n for n, (name, _) in SECTIONS.items()}
# what ``hlmc bench`` runs without --sections (experiments/gpu_session.sh reads it)
DEFAULT_SECTIONS: tuple[int, ...] = (1, 2, 3, 4, 5)


@dataclasses.dataclass(frozen=True)
class BenchOptions:
    """What ``hlmc bench`` was asked to do (validated by :func:`options`)."""

    quick: bool = False
    sections: tuple[int, ...] = DEFAULT_SECTIONS
    out_dir: str | None = None
    reps: int = 3
    devices: int | None = None
    budget: float | None = None
    steps: int | None = None
    train: tuple[tuple[str, Any], ...] = ()

    @property
    def out(self) -> str:
        if self.out_dir:
            return self.out_dir
        return DEFAULT_OUT_QUICK if self.quick else DEFAULT_OUT


def parse_sections(text: str | tuple | list) -> tuple[int, ...]:
    """'1,3,5' -> (1, 3, 5); numbers 1-7 or section names; rejects anything else."""
    parts = text if isinstance(text, list | tuple) else str(text).replace(" ", "").split(",")
    out = []
    for p in parts:
        p = str(p).strip()
        if not p:
            continue
        n = SECTIONS_BY_NAME.get(p)
        if n is None:
            try:
                n = int(p)
            except ValueError:
                n = -1
        if n not in SECTIONS:
            raise BenchError(f"--sections: unknown section {p!r}; choose from 1-{max(SECTIONS)} "
                             f"({', '.join(f'{k} {v[0]}' for k, v in SECTIONS.items())})")
        if n not in out:
            out.append(n)
    if not out:
        raise BenchError(f"--sections needs at least one section (1-{max(SECTIONS)})")
    return tuple(sorted(out))


def sim_options(plan: Plan):
    """The env's SimOptions with the plan's ``solver_iterations`` and ``ls_iterations``
    (those given)."""
    ov = dict(plan.train_overrides)
    given = {"iterations": ov.get("solver_iterations"), "ls_iterations": ov.get("ls_iterations")}
    return SimOptions(**{k: int(v) for k, v in given.items() if v is not None})


def options(quick=False, sections=DEFAULT_SECTIONS, out_dir=None, reps=3, devices=None,
            budget=None, steps=None, train=None) -> BenchOptions:
    """Validated :class:`BenchOptions` from the CLI's values (raises :class:`BenchError`)."""
    if int(reps) < 1:
        raise BenchError(f"--reps must be >= 1, got {reps}")
    if devices is not None and int(devices) < 1:
        raise BenchError(f"--devices must be >= 1, got {devices}")
    if budget is not None and not float(budget) > 0:
        raise BenchError(f"--budget must be > 0 seconds, got {budget}")
    if steps is not None and int(steps) < 1:
        raise BenchError(f"--steps must be >= 1, got {steps}")
    return BenchOptions(bool(quick), parse_sections(sections), out_dir, int(reps),
                        None if devices is None else int(devices),
                        None if budget is None else float(budget),
                        None if steps is None else int(steps), parse_train_overrides(train))


@dataclasses.dataclass(frozen=True)
class Plan:
    """Sizes of every measurement (derived from the options; never mutated)."""

    quick: bool
    reps: int
    env_counts: tuple[int, ...]
    env_ticks: int  # control ticks per call (each n_substeps physics steps)
    members: tuple[int, ...]
    batches: tuple[int, ...]
    hidden: tuple[int, ...]
    updates_per_call: int
    update_buffer: int
    train_overrides: tuple[tuple[str, Any], ...]
    ttt_steps: int  # env-step budget of section 3
    ttt_seconds: float  # training wall budget of section 3
    peer_steps: int  # env-step budget of section 4 (ours; brax runs to where ours got)
    peer_seconds: float
    peer_evals: int  # brax evaluations over its run
    memory_grid: tuple[tuple[int, int], ...]
    memory_iters: int
    budgets: tuple[tuple[int, float], ...]
    devices: int = 1  # sections 3-5 (the trainer's --devices); 1 and 2 use one device

    def budget(self, section: int) -> float:
        return dict(self.budgets)[section]


_QUICK_TRAIN = (("num_envs", 8), ("collect_steps", 2), ("grad_steps", 2), ("batch_size", 32),
                ("buffer_size", 2_000), ("warmup_steps", 32), ("iters_per_chunk", 5),
                ("eval_trials", 2), ("members", 2), ("hidden", (32, 32)),
                ("episode_time", 2.0))


def make_plan(o: BenchOptions) -> Plan:
    """The sizes of ``o``'s run (full, or ``--quick``'s tiny ones), its budgets and devices."""
    if o.quick:
        train = dict(_QUICK_TRAIN)
        train.update(dict(o.train))
        steps = o.steps or 160
        # quick sections are sized by work (tiny step counts), not time: the budget only
        # guards a run away (a loaded 2-core CI machine took 150 s+ for brax's peer run)
        budgets = {s: 900.0 for s in SECTIONS}
        plan = Plan(True, o.reps, (16, 64), 10, (1, 2), (32,), (32, 32), 10, 1_000,
                    tuple(train.items()), steps, 60.0, steps, 60.0, 3,
                    ((8, 1_000), (16, 1_000), (8, 4_000)), 2, tuple(budgets.items()))
    else:
        budgets = {1: 480.0, 2: 180.0, 3: 420.0, 4: 540.0, 5: 300.0, 6: 420.0, 7: 1800.0}
        plan = Plan(False, o.reps, (1_024, 4_096, 16_384, 65_536), 200, (1, 2, 5, 10),
                    (256, 4_096), (256, 256), 200, 100_000, o.train,
                    o.steps or 5_000_000, 300.0, o.steps or 2_000_000, 150.0, 16,
                    ((1_024, 1_000_000), (4_096, 1_000_000), (16_384, 1_000_000),
                     (1_024, 100_000), (1_024, 4_000_000)), 5, tuple(budgets.items()))
    if o.budget is not None:
        plan = dataclasses.replace(plan, budgets=tuple((s, o.budget) for s in SECTIONS))
    return dataclasses.replace(plan, devices=o.devices or 1)


def train_config(plan: Plan, method: str, **extra):
    """The fast preset for ``method`` on velocity / case 1 with the plan's overrides
    (and ``extra``), sorted into TrainConfig, env and SAC fields for
    :func:`hybrid_lmc_jax.training.presets.build_config`."""
    ov = dict(plan.train_overrides)
    ov.update(extra)
    sac = {k: ov.pop(k) for k in ("hidden", "critic_dtype", "flat_updates", *_SAC_FLOATS)
           if k in ov}
    env: dict[str, Any] = {"task": "velocity", "params": get_case("case1"),
                           "sim": sim_options(plan)}
    ov.pop("solver_iterations", None)  # in sim
    ov.pop("ls_iterations", None)
    if "reward_k" in ov:
        env["reward_k"] = tuple(float(k) for k in ov.pop("reward_k"))
    if "episode_time" in ov:
        env["episode_time"] = float(ov.pop("episode_time"))
    if get_method(method).fusion != "fused":
        ov.pop("members", None)
    return build_config("fast", method, env=env, sac=sac, **ov)


def config_record(cfg) -> dict:
    """The TrainConfig fields a section's ``params.config`` records."""
    keys = ("method", "num_envs", "members", "collect_steps", "grad_steps", "batch_size",
            "buffer_size", "warmup_steps", "iters_per_chunk", "eval_trials", "eval_in_chunk",
            "seed")
    rec = {k: getattr(cfg, k) for k in keys}
    rec.update(hidden=list(cfg.sac.hidden), critic_dtype=cfg.sac.critic_dtype,
               flat_updates=cfg.sac.flat_updates, lr=cfg.sac.lr,
               init_alpha=cfg.sac.init_alpha, reward_scale=cfg.sac.reward_scale,
               gamma=cfg.sac.gamma, polyak=cfg.sac.polyak, episode_time=cfg.env.episode_time,
               task=cfg.env.task, solver_iterations=cfg.env.sim.iterations,
               ls_iterations=cfg.env.sim.ls_iterations,
               reward_k=list(cfg.env.reward_k))
    return rec


def plan_json(plan: Plan) -> dict:
    """``plan`` as JSON values (what section 5 hands its child processes)."""
    return json.loads(json.dumps(dataclasses.asdict(plan)))


def plan_from_json(d: dict) -> Plan:
    """Inverse of :func:`plan_json` (lists back to the tuples Plan holds)."""
    def tup(x):
        return tuple(tup(v) for v in x) if isinstance(x, list) else x

    return Plan(**{k: tup(v) for k, v in d.items()})
