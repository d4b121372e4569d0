"""EnvConfig (and the dataclasses inside it) from JSON-able dicts: config.json, npz exports.

The one reader of a stored env config (``training.configio`` builds TrainConfig around
it). Files written before the multi-body plant carry no ``sim.plant`` and no
``params.torso_com_x``: they were trained on the robot as its own WIP model, so they read
as the ``wip`` plant with the torso CoM on the axle-hip line, which is what they ran on.
"""

from __future__ import annotations

import dataclasses

from hybrid_lmc_jax.envs.satyrr_env import EnvConfig
from hybrid_lmc_jax.robot import ParamRanges, PhysicalParams, SimOptions

ENV_NESTED = {"env": EnvConfig, "sim": SimOptions, "params": PhysicalParams,
              "randomize": ParamRanges}


def build(cls, d: dict, nested: dict = ENV_NESTED):
    """``cls(**d)`` with nested dataclasses (by field name in ``nested``) built too and
    JSON lists turned back into tuples; ValueError naming an unknown field."""
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected an object, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)}")
    kw = {}
    for k, v in d.items():
        if k in nested and v is not None:
            v = build(nested[k], legacy_env(v) if nested[k] is EnvConfig else v, nested)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kw[k] = v
    return cls(**kw)


def legacy_env(d: dict) -> dict:
    """An env dict of a file from before the multi-body plant, read as the ``wip`` plant it
    was trained on (module docstring); a current one is returned as it is."""
    if not isinstance(d, dict):
        return d
    sim = d.get("sim")
    if isinstance(sim, dict) and "plant" in sim:
        return d
    d = {**d, "sim": {**(sim or {}), "plant": "wip"}}
    if isinstance(d.get("params"), dict) and "torso_com_x" not in d["params"]:
        d["params"] = {**d["params"], "torso_com_x": 0.0}
    return d


def env_config_from_dict(d: dict) -> EnvConfig:
    """EnvConfig (with SimOptions, PhysicalParams, ParamRanges) from ``dataclasses.asdict``."""
    return build(EnvConfig, legacy_env(d))
