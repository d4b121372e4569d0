"""The learners as one table: what the trainer, the policy, the config files, the export
and the method table need of a learner (SAC, DDPG), one row each. A learner is its own
module and its row here; nothing else names it.

Each row gives the learner's

* ``config``: its hyperparameter dataclass (frozen, hashable, with ``hidden``: the actor's
  hidden widths). TrainConfig and PolicySpec get a field per row from :func:`learner_fields`,
  named as the learner and holding its config (``TrainConfig.sac``, ``PolicySpec.ddpg``;
  :func:`config_of`); config.json keeps it under that name, a policy file under
  ``<name>_config``;
* ``init(cfg, key, obs_dim, act_dim) -> state``: one fresh agent, a pytree whose
  ``actor_params`` are the actor's parameters (an ensemble vmaps it, and stacks it);
* ``update(cfg, state, batch, key) -> (state, metrics)``: one gradient step on a
  :class:`~hybrid_lmc_jax.agents.sac.Transition` batch (scalar metrics). A learner of the
  fused methods also takes ``fused``, a :class:`~hybrid_lmc_jax.agents.sac.FusedPolicy`:
  its losses then act with eq. (3)'s executed policy (``TrainConfig.actor_loss_at``);
* ``act(cfg, actor_params, obs, key, deterministic) -> action`` in [-1, 1]: how a
  ``direct`` method acts (``deterministic`` may be traced);
* ``networks(cfg, act_dim)``: its networks, ``.actor`` among them (the fused rule of
  eqs. (3)-(5) reads the members' Gaussians from it);
* ``actor_kind``: what its actor is in a policy file, ``"gaussian"`` (last layer
  ``[mu | log_std]``, 2 act_dim outputs, tanh of mu) or ``"deterministic"`` (act_dim
  outputs, tanh). The actor is the MLP of :mod:`hybrid_lmc_jax.agents.networks`
  (``Dense_0 ... Dense_n``); ``deploy.py`` computes its forward pass in numpy by kind (it
  is a standalone file for the robot computer and imports nothing of the package);
* ``methods``: the methods it brings, ``(name, members, fusion, lqr_in_loop)`` each (a
  :class:`~hybrid_lmc_jax.methods.Method`'s fields but its learner); ``methods.py`` puts
  them in its table, in the order its docstring gives (no learning, model-free,
  residual, fused without and with the LQR; by name within each).

Adding a learner, say TD3 (deterministic actor, twin critics, delayed actor updates),
touches two files:

1. ``agents/td3.py``: ``TD3Config`` (with ``hidden``), ``td3_init``, ``td3_update``,
   ``td3_act``, ``make_td3_networks``, following ``agents/ddpg.py``;
2. its row here, last (the rows' order is the fields' order, and PolicySpec's configs
   may be given by position: ``PolicySpec(method, sac, ddpg)``)::

       "td3": Learner("td3", TD3Config, td3_init, td3_update, td3_act,
                      make_td3_networks, "deterministic",
                      methods=(("td3", 1, "direct", False), ("td3_lqr", 1, "direct", True))),

That gives ``TrainConfig.td3`` and ``PolicySpec.td3`` (default ``TD3Config()``),
config.json's ``"td3"``, a policy file's ``td3_config``, ``build_config(..., td3=...)``
and the methods ``td3`` and ``td3_lqr`` (``hlmc train --method td3``, listed in the CLI's
help texts). A learner whose actor is of a new kind also needs that kind's forward pass
in ``deploy.py``. ``tests/test_agents.py`` checks every row, and that a row added to the
table reaches all of these.

The trainer's init and update, the policy's ``act``, config.json's reader
(``training/configio.py``), the TrainConfig builder (``training/presets.build_config``:
each learner's config by its name), bench's ``--train`` parser (``bench/overrides.py``),
the export (``export.py``) and the method table dispatch through this table; no other
code of the package tests a learner's name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from hybrid_lmc_jax.agents.ddpg import (
    DDPGConfig,
    ddpg_act,
    ddpg_init,
    ddpg_update,
    make_ddpg_networks,
)
from hybrid_lmc_jax.agents.sac import SACConfig, make_sac_networks, sac_act, sac_init, sac_update


@dataclasses.dataclass(frozen=True)
class Learner:
    """One learner's row (module docstring)."""

    name: str
    config: type
    init: Callable
    update: Callable
    act: Callable
    networks: Callable
    actor_kind: str  # "gaussian" | "deterministic"
    methods: tuple[tuple[str, int, str, bool], ...] = ()  # (name, members, fusion, lqr_in_loop)


LEARNERS: dict[str, Learner] = {
    "sac": Learner("sac", SACConfig, sac_init, sac_update, sac_act, make_sac_networks,
                   "gaussian",
                   methods=(("sac", 1, "direct", False), ("sac_lqr", 1, "direct", True),
                            ("bcf", 10, "fused", False), ("hybrid_lmc", 10, "fused", True))),
    "ddpg": Learner("ddpg", DDPGConfig, ddpg_init, ddpg_update, ddpg_act, make_ddpg_networks,
                    "deterministic",
                    methods=(("ddpg", 1, "direct", False), ("ddpg_lqr", 1, "direct", True))),
}

STUB = "sac"
"""The learner whose state a method without one (the LQR) carries, never trained: every
method's TrainState has an agent of the same pytree structure."""


def get_learner(name: str) -> Learner:
    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}; choose one of {', '.join(LEARNERS)}")
    return LEARNERS[name]


def learner_of(method) -> Learner:
    """The learner of a :class:`~hybrid_lmc_jax.methods.Method` (the LQR: :data:`STUB`)."""
    return get_learner(method.learner or STUB)


def learner_fields(after: str):
    """Class decorator, under ``@dataclasses.dataclass``: a field per learner, named as it
    and holding its config (default: the config's default), in the table's order right
    after the field ``after``. TrainConfig and PolicySpec get their learners' fields so."""

    def add(cls):
        own = list(cls.__dict__.get("__annotations__", {}).items())
        clash = sorted(set(LEARNERS) & {name for name, _ in own})
        if clash:
            raise TypeError(f"{cls.__name__} has fields named as learners: {clash}")
        at = [name for name, _ in own].index(after) + 1
        rows = [(name, learner.config) for name, learner in LEARNERS.items()]
        cls.__annotations__ = dict(own[:at] + rows + own[at:])
        for name, config in rows:
            setattr(cls, name, config())
        return cls

    return add


def config_of(owner, learner: Learner):
    """``learner``'s hyperparameters in a TrainConfig or PolicySpec (its field by name)."""
    return getattr(owner, learner.name)


def configs_of(owner) -> dict:
    """{learner name: its hyperparameters} of a TrainConfig or PolicySpec, every learner."""
    return {name: getattr(owner, name) for name in LEARNERS}


def actor_kind(method) -> str:
    """What a method's actor is in a policy file: its learner's kind, ``"none"`` without."""
    return get_learner(method.learner).actor_kind if method.learner else "none"
