"""``hlmc bench --train KEY=VALUE,...``: the override parser (every mistake a one-line
:class:`BenchError`). Keys: TrainConfig's scalar fields, plus ``_EXTRA_KEYS`` (SAC widths,
dtype, optimizer layout and hyperparameters, the env's episode length and reward weights,
the solver's and line search's iterations), which
:func:`hybrid_lmc_jax.bench.plan.train_config` puts where they belong."""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

from hybrid_lmc_jax.agents.learners import LEARNERS
from hybrid_lmc_jax.agents.networks import compute_dtype
from hybrid_lmc_jax.training.trainer import TrainConfig


class BenchError(ValueError):
    """A mistake in the bench's options (one line; the CLI exits with status 2)."""


# TrainConfig fields --train may set (scalars), plus these nested / env ones
_EXTRA_KEYS = {"hidden": "SAC hidden widths, e.g. 256x256",
               "critic_dtype": "SAC critics' matmul dtype, float32 or bfloat16",
               "flat_updates": "SAC's Adam and Polyak on one flat buffer per network, "
                               "true or false (SACConfig.flat_updates)",
               "episode_time": "episode length in s (env)",
               "reward_k": "eq. (6)'s tracking weights K_x x K_theta, e.g. 5x5 (env; paper "
                           "0.1x0.1)",
               "solver_iterations": "MuJoCo constraint solver iterations (SimOptions; "
                                    "sections 1, 3-5)",
               "ls_iterations": "MuJoCo line-search iterations (SimOptions; sections 1, "
                                "3-5)"}
# SACConfig's scalar hyperparameters, each with the open interval it must lie in (lo, hi)
_SAC_FLOATS = {"lr": (0.0, math.inf), "init_alpha": (0.0, math.inf), "gamma": (0.0, 1.0),
               "polyak": (0.0, 1.0), "reward_scale": (0.0, math.inf),
               "target_entropy": (-math.inf, math.inf), "alpha_max": (0.0, math.inf)}
_EXTRA_KEYS.update({k: f"SAC {k} (SACConfig)" for k in _SAC_FLOATS})


def _train_field_types() -> dict[str, type]:
    out = {}
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("method", "env", *LEARNERS):  # nested: not scalars
            continue
        d = f.default
        out[f.name] = int if f.name == "members" else type(d)
    return out


def parse_train_overrides(text: str | None) -> tuple[tuple[str, Any], ...]:
    """'num_envs=2048,batch_size=1024,hidden=256x256' -> (("num_envs", 2048), ...)."""
    if not text:
        return ()
    types_ = _train_field_types()
    out: dict[str, Any] = {}
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise BenchError(f"--train: expected KEY=VALUE, got {item!r}")
        k, v = (s.strip() for s in item.split("=", 1))
        if k in _EXTRA_PARSERS:
            out[k] = _EXTRA_PARSERS[k](k, v)
        elif k in types_:
            out[k] = _typed(k, v, types_[k])
        else:
            known = ", ".join(sorted([*types_, *_EXTRA_KEYS]))
            raise BenchError(f"--train: unknown key {k!r}; known: {known}")
    return tuple(out.items())


def _typed(key: str, text: str, tp: type):
    """A TrainConfig scalar field's value (ints may be written 1e6)."""
    try:
        if tp is bool:
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return text.lower() in ("true", "1")
        return tp(float(text)) if tp is int and re.fullmatch(r"[0-9.eE+]+", text) else tp(text)
    except ValueError:
        raise BenchError(f"--train: {key} must be {tp.__name__}, got {text!r}") from None


def _hidden(key: str, text: str) -> tuple[int, ...]:
    try:
        hid = tuple(int(x) for x in text.lower().split("x") if x)
    except ValueError:
        hid = ()
    if not hid or min(hid) < 1:
        raise BenchError(f"--train: hidden must look like 256x256, got {text!r}")
    return hid


def _dtype(key: str, text: str) -> str:
    try:
        compute_dtype(text)
    except ValueError as e:
        raise BenchError(f"--train: {key}: {e}") from None
    return text


def _reward_k(key: str, text: str) -> tuple[float, float]:
    try:
        k = tuple(float(x) for x in text.lower().split("x"))
    except ValueError:
        k = ()
    if len(k) != 2 or min(k) < 0 or not all(math.isfinite(v) for v in k):
        raise BenchError(f"--train: {key} must look like 0.1x0.1 (K_x x K_theta, each >= 0), "
                         f"got {text!r}")
    return k


def _iterations(key: str, text: str) -> int:
    val = _typed(key, text, int)
    if val < 1:
        raise BenchError(f"--train: {key} must be >= 1, got {text!r}")
    return val


def _sac_float(key: str, text: str) -> float:
    lo, hi = _SAC_FLOATS[key]
    try:
        v = float(text)
    except ValueError:
        raise BenchError(f"--train: {key} must be a number, got {text!r}") from None
    if not lo < v < hi:
        raise BenchError(f"--train: {key} must lie in ({lo:g}, {hi:g}), got {text!r}")
    return v


# how each of _EXTRA_KEYS is read: (key, text) -> value, or a one-line BenchError
_EXTRA_PARSERS = {"hidden": _hidden, "critic_dtype": _dtype,
                  "flat_updates": lambda k, v: _typed(k, v, bool),
                  "episode_time": lambda k, v: _typed(k, v, float), "reward_k": _reward_k,
                  "solver_iterations": _iterations, "ls_iterations": _iterations,
                  **dict.fromkeys(_SAC_FLOATS, _sac_float)}
assert set(_EXTRA_PARSERS) == set(_EXTRA_KEYS)
