"""A training's configuration on disk: TrainConfig / EnvConfig to and from JSON-able
dicts (config.json, npz exports, resume), and a training directory's config.json, which
holds the TrainConfig and the runs (:mod:`hybrid_lmc_jax.training.runs`)."""

from __future__ import annotations

import dataclasses
import json
import os

from hybrid_lmc_jax.agents.learners import LEARNERS
from hybrid_lmc_jax.envs.config_io import ENV_NESTED, build, env_config_from_dict
from hybrid_lmc_jax.fileio import atomic_write_text, to_jsonable
from hybrid_lmc_jax.training.checkpoint import latest_checkpoint
from hybrid_lmc_jax.training.runs import Run
from hybrid_lmc_jax.training.trainer import TrainConfig, resolved_prior_units

# the dataclasses inside a TrainConfig: the env's, and each learner's config by its name
_NESTED = {**ENV_NESTED, **{name: learner.config for name, learner in LEARNERS.items()}}

__all__ = ["config_doc", "env_config_from_dict", "has_training", "load_config", "same_config",
           "save_config", "to_dict", "train_config_from_dict"]


def to_dict(cfg) -> dict:
    """A config as JSON-able dict; a TrainConfig's prior_units resolved (the method's
    default written out), so a file says which units its training used."""
    d = to_jsonable(dataclasses.asdict(cfg))
    if isinstance(cfg, TrainConfig):
        d["prior_units"] = resolved_prior_units(cfg)
    return d


def train_config_from_dict(d: dict) -> TrainConfig:
    """The TrainConfig of a dict from :func:`to_dict`. One written before prior_units was
    a field trained with eq. (3)'s prior in action units, the only units then."""
    return build(TrainConfig, {"prior_units": "action", **d}, _NESTED)


def config_doc(cfg: TrainConfig, runs: list[Run]) -> dict:
    """The JSON document of config.json for ``cfg`` and ``runs``."""
    return {"train_config": to_dict(cfg),
            "runs": [r._asdict() for r in runs]}


def save_config(out_dir: str, cfg: TrainConfig, runs: list[Run]) -> None:
    doc = config_doc(cfg, runs)
    atomic_write_text(os.path.join(out_dir, "config.json"), json.dumps(doc, indent=2) + "\n")


def has_training(out_dir: str) -> bool:
    """Does ``out_dir`` hold checkpoints of a training?"""
    return latest_checkpoint(os.path.join(out_dir, "checkpoints")) is not None


def same_config(out_dir: str, cfg: TrainConfig, runs: list[Run]) -> bool:
    """Does ``out_dir`` hold a training of exactly ``cfg`` and ``runs`` (its config.json)?"""
    try:
        with open(os.path.join(out_dir, "config.json")) as f:
            have = json.load(f)
    except (OSError, ValueError):
        return False
    return have == json.loads(json.dumps(config_doc(cfg, runs)))


def _axes(values) -> tuple[float, ...]:
    """A run's parameter bound over robot.params.AXES; one written before torso_com_x
    was a parameter (4 numbers) ran on the wip plant, whose offset is 0."""
    values = tuple(float(v) for v in values)
    return values + (0.0,) if len(values) == 4 else values


def load_config(out_dir: str) -> tuple[TrainConfig, list[Run]]:
    """The TrainConfig and runs of a training directory (its config.json). Raises
    FileNotFoundError (no config.json) or ValueError/KeyError/TypeError (unreadable)."""
    with open(os.path.join(out_dir, "config.json")) as f:
        doc = json.load(f)
    cfg = train_config_from_dict(doc["train_config"])
    runs = [Run(r["name"], int(r["seed"]), _axes(r["phys_lo"]), _axes(r["phys_hi"]),
                r.get("task", cfg.env.task), r.get("method", cfg.method),
                r.get("obs_mask", cfg.env.obs_mask))
            for r in doc["runs"]]
    return cfg, runs
