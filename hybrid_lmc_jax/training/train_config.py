"""The training run's configuration, :class:`TrainConfig` (the trainer's input; the
host loop, the presets, config.json and the CLI build and read it)."""

from __future__ import annotations

import dataclasses

from hybrid_lmc_jax.agents.fusion import SIGMA_H2
from hybrid_lmc_jax.agents.learners import learner_fields
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.methods import FUSED_METHODS, get_method, in_words

PRIOR_UNITS = ("action", "torque_limit")  # TrainConfig.prior_units


@dataclasses.dataclass(frozen=True)
@learner_fields(after="normalize_obs")
class TrainConfig:
    """A training run. RL hyperparameters follow the paper (Training Details) by default:
    SAC with automatic temperature, gamma 0.99, polyak 0.995, learning rate 1e-3, Adam."""

    method: str = "hybrid_lmc"
    env: EnvConfig = EnvConfig()
    num_envs: int = 16  # parallel envs
    members: int | None = None  # ensemble size M (None: the method's default, 10 or 1)
    total_steps: int = 100_000  # env steps, summed over envs
    collect_steps: int = 4  # ticks per env per iteration (K)
    grad_steps: int = 4  # gradient steps of every member per iteration (G)
    batch_size: int = 256  # minibatch per member
    buffer_size: int = 1_000_000
    warmup_steps: int = 2_000  # env steps before the first update
    sigma_h2: float = SIGMA_H2  # the LQR prior's variance, eq. (3)
    agent_selection: str = "all"  # all | random_one (see the module docstring)
    # which policy a fused method's members take their losses' actions from: their own
    # pi_m ("own") or eq. (3)'s executed phi ("fused"); agents/sac.py's docstring
    actor_loss_at: str = "own"
    # the units of eq. (3)'s prior mean mu_H = tau_LQR / u (the paper gives none):
    # "action", u = the residual's action_scale (tau_LQR in the residual's own action
    # units), or "torque_limit", u = the wheel torque limit (the actuator's normalized
    # units); None: the method's default (resolved_prior_units), torque_limit for Hybrid
    # LMC (experiments/results/gpu_h100/learning_candidates/ has the evidence), action for
    # the rest, and a value equal to it is kept as None (so that a config read back from
    # its file, which says the units, equals the one written);
    # experiments/prior_mean.py measures what each adds to the LQR
    prior_units: str | None = None
    # the networks take running-normalised observations (agents/obs_norm.py; the paper is
    # silent); what leaves the trainer is the actor on raw observations
    normalize_obs: bool = False
    # here, each learner's hyperparameters in a field named as it (sac: SACConfig, ddpg:
    # DDPGConfig, ...), from agents/learners.py's table (learner_fields)
    iters_per_chunk: int = 50  # iterations per jitted chunk (host work in between)
    eval_every: int = 1  # chunks between evaluations
    # evaluations run together: the actors of up to eval_batch evaluated chunks are kept
    # and evaluated in one program (vmapped), before a checkpoint and at the end at the
    # latest; each is still the actor of its own chunk. The evaluation's 1,000 sequential
    # ticks are latency-bound on a GPU: on one H200, 10 of them for Table II's 5-run
    # hybrid_lmc group took ~5.2 s, against ~3 s for one on the H100
    # (experiments/results/wip_plant/gpu_h200/table2_hybrid_lmc_57645cd/).
    eval_batch: int = 1
    # the evaluation stepped inside the training (training/eval_lanes.py): each evaluated
    # chunk's actor is evaluated by extra env lanes of the following chunks, one
    # evaluation tick per collection tick in the same env.step as the training envs (more
    # where chunks are short, so that one ends within 10 chunks); the same trials and
    # numbers as the evaluation after the chunk, which it replaces (eval_batch unused).
    # Its records come when it ends; checkpoints keep the evaluations in flight, and a
    # training's end finishes them (docs/design.md, "Best model"). Off until measured on
    # a GPU.
    eval_in_chunk: bool = False
    eval_trials: int = 8
    checkpoint_every: int = 5  # chunks between checkpoints
    checkpoint_buffer: bool = True  # include the replay buffer (needed for exact resume)
    stagger: bool = True  # start each env's first episode at a random tick (module docstring)
    seed: int = 0

    def __post_init__(self):
        m = get_method(self.method)
        if self.agent_selection not in ("all", "random_one"):
            raise ValueError(f"agent_selection must be 'all' or 'random_one', got "
                             f"{self.agent_selection!r}")
        for name in ("num_envs", "collect_steps", "grad_steps", "batch_size", "buffer_size",
                     "iters_per_chunk", "eval_trials", "total_steps", "eval_every",
                     "eval_batch"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.actor_loss_at not in ("own", "fused"):
            raise ValueError(f"actor_loss_at must be 'own' or 'fused', got "
                             f"{self.actor_loss_at!r}")
        if self.actor_loss_at == "fused" and m.fusion != "fused":
            raise ValueError(f"actor_loss_at='fused' is the reading of eq. (3)'s fused "
                             f"methods ({', '.join(FUSED_METHODS)}); method {m.name} has "
                             "no fusion")
        if self.prior_units not in (None, *PRIOR_UNITS):
            raise ValueError(f"prior_units must be {in_words(PRIOR_UNITS)}, got "
                             f"{self.prior_units!r}")
        if self.prior_units not in (None, "action") and not _prior_beside_lqr(m):
            raise ValueError(f"prior_units={self.prior_units!r} is Hybrid LMC's choice (the "
                             f"prior's mean beside the additive LQR); method {m.name} "
                             "executes no LQR beside its prior")
        if self.prior_units == _default_prior_units(m):  # one value for one training:
            object.__setattr__(self, "prior_units", None)  # equal configs compare equal
        if int(self.warmup_steps) < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.members is not None and self.members < 1:
            raise ValueError(f"members must be >= 1, got {self.members}")
        if self.members not in (None, 1) and m.fusion != "fused":
            raise ValueError(f"method {m.name} has a single agent; --members applies to "
                             f"{in_words(FUSED_METHODS, 'and')}")
        if not self.sigma_h2 > 0:
            raise ValueError(f"sigma_h2 must be > 0, got {self.sigma_h2}")
        if self.num_envs * self.collect_steps > self.buffer_size:
            raise ValueError("buffer_size must hold at least one iteration's transitions "
                             f"({self.num_envs * self.collect_steps})")


def _prior_beside_lqr(m) -> bool:
    """Does method ``m`` execute eq. (3)'s prior beside an additive LQR (Hybrid LMC)?"""
    return m.fusion == "fused" and m.lqr_in_loop


def resolved_prior_units(cfg: TrainConfig) -> str:
    """``cfg.prior_units``, else the method's default: "torque_limit" where eq. (3)'s prior
    sits beside the additive LQR (Hybrid LMC), "action" for every other method."""
    return cfg.prior_units or _default_prior_units(get_method(cfg.method))


def _default_prior_units(m) -> str:
    return "torque_limit" if _prior_beside_lqr(m) else "action"


def for_method(cfg: TrainConfig, method: str) -> TrainConfig:
    """``cfg`` for another method (e.g. the LQR beside a training, on its env and trials):
    the method's own choices (members, prior_units, actor_loss_at) back to its defaults."""
    return dataclasses.replace(cfg, method=method, members=None, prior_units=None,
                               actor_loss_at="own")
