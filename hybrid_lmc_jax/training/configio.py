"""TrainConfig / EnvConfig to and from JSON-able dicts (config.json, npz exports, resume)."""

from __future__ import annotations

import dataclasses

from hybrid_lmc_jax.agents import DDPGConfig, SACConfig
from hybrid_lmc_jax.envs import EnvConfig, ParamRanges
from hybrid_lmc_jax.robot import PhysicalParams, SimOptions
from hybrid_lmc_jax.training.checkpoint import to_jsonable
from hybrid_lmc_jax.training.trainer import TrainConfig

_NESTED = {"env": EnvConfig, "sim": SimOptions, "params": PhysicalParams,
           "randomize": ParamRanges, "sac": SACConfig, "ddpg": DDPGConfig}


def to_dict(cfg) -> dict:
    return to_jsonable(dataclasses.asdict(cfg))


def _build(cls, d: dict):
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected an object, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)}")
    kw = {}
    for k, v in d.items():
        if k in _NESTED and v is not None:
            v = _build(_NESTED[k], v)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kw[k] = v
    return cls(**kw)


def train_config_from_dict(d: dict) -> TrainConfig:
    return _build(TrainConfig, d)


def env_config_from_dict(d: dict) -> EnvConfig:
    return _build(EnvConfig, d)
