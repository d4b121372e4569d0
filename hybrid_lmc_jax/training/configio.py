"""TrainConfig / EnvConfig to and from JSON-able dicts (config.json, npz exports, resume)."""

from __future__ import annotations

import dataclasses

from hybrid_lmc_jax.agents import DDPGConfig, SACConfig
from hybrid_lmc_jax.envs.config_io import ENV_NESTED, build, env_config_from_dict
from hybrid_lmc_jax.training.checkpoint import to_jsonable
from hybrid_lmc_jax.training.trainer import TrainConfig

_NESTED = {**ENV_NESTED, "sac": SACConfig, "ddpg": DDPGConfig}

__all__ = ["env_config_from_dict", "to_dict", "train_config_from_dict"]


def to_dict(cfg) -> dict:
    return to_jsonable(dataclasses.asdict(cfg))


def train_config_from_dict(d: dict) -> TrainConfig:
    return build(TrainConfig, d, _NESTED)
