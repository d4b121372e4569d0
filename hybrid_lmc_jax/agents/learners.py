"""The learners as one table: what the trainer, the policy, the config files and the export
need of a learner (SAC, DDPG), one row each, as :mod:`hybrid_lmc_jax.methods` is for the
methods (a method names its learner: ``Method.learner``).

Each row gives the learner's

* ``config``: its hyperparameter dataclass (frozen, hashable, with ``hidden``: the actor's
  hidden widths). A TrainConfig and a PolicySpec hold it in the field named as the
  learner (``TrainConfig.sac``, ``PolicySpec.ddpg``; :func:`config_of`); config.json keeps
  it under that name, a policy file under ``<name>_config``;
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
  is a standalone file for the robot computer and imports nothing of the package).

Adding a learner, say TD3 (deterministic actor, twin critics, delayed actor updates):

1. ``agents/td3.py``: ``TD3Config`` (with ``hidden``), ``td3_init``, ``td3_update``,
   ``td3_act``, ``make_td3_networks``, following ``agents/ddpg.py``;
2. its row here::

       "td3": Learner("td3", TD3Config, td3_init, td3_update, td3_act,
                      make_td3_networks, "deterministic"),

   and the methods that use it in ``methods.py`` (``Method("td3", "td3", 1, "direct",
   False)``); a learner whose actor is of a new kind also needs that kind's forward pass
   in ``deploy.py``;
3. its config's field ``td3: TD3Config = TD3Config()`` in ``TrainConfig``
   (training/trainer.py, beside ``sac`` and ``ddpg``) and at the end of ``PolicySpec``
   (agents/policy.py): where a training's and a policy's hyperparameters live.
   ``tests/test_agents.py`` checks that every row has them.

The trainer's init and update, the policy's ``act``, config.json's reader
(``training/configio.py``), the TrainConfig builder (``training/presets.build_config``:
each learner's config by its name), bench's ``--train`` parser (``bench/overrides.py``)
and the export (``export.py``) dispatch through this table; no other code of the
package tests a learner's name.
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


LEARNERS: dict[str, Learner] = {
    "sac": Learner("sac", SACConfig, sac_init, sac_update, sac_act, make_sac_networks,
                   "gaussian"),
    "ddpg": Learner("ddpg", DDPGConfig, ddpg_init, ddpg_update, ddpg_act, make_ddpg_networks,
                    "deterministic"),
}
LEARNER_NAMES = tuple(LEARNERS)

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


def config_of(owner, learner: Learner):
    """``learner``'s hyperparameters in a TrainConfig or PolicySpec (its field by name)."""
    return getattr(owner, learner.name)


def configs_of(owner) -> dict:
    """{learner name: its hyperparameters} of a TrainConfig or PolicySpec, every learner."""
    return {name: getattr(owner, name) for name in LEARNERS}


def actor_kind(method) -> str:
    """What a method's actor is in a policy file: its learner's kind, ``"none"`` without."""
    return get_learner(method.learner).actor_kind if method.learner else "none"
