"""Tracking metrics of the paper: RMSE of position, velocity and pitch (and yaw where the
task commands it) against the desired values, and, for a trial that falls, the fraction of
the episode it lasted (the paper's numbers in parentheses).

The RMSE of a trial is taken over the ticks it was alive (a fallen robot's tail is not
counted); trial RMSEs are then averaged over trials, as the paper averages 5 trials.
Everything is computed from running sums, so a rollout of any length costs O(batch)
memory: :class:`RunningErrors` is the scan carry, :func:`finalize` turns it into metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

CHANNELS = ("position", "velocity", "pitch", "yaw")


class RunningErrors(NamedTuple):
    """Per-trial running sums: squared errors (..., 4), alive ticks, fell flag, return."""

    sq: jax.Array
    alive_ticks: jax.Array
    fell: jax.Array
    ret: jax.Array


def init_errors(batch_shape=()) -> RunningErrors:
    z = jnp.zeros(batch_shape, jnp.float32)
    return RunningErrors(jnp.zeros(batch_shape + (4,), jnp.float32), z, z, z)


def errors_of(metrics: dict) -> jax.Array:
    """Tracking errors (..., 4) [position, velocity, pitch, yaw] from env metrics."""
    yaw_err = (metrics["yaw_des"] - metrics["yaw"] + jnp.pi) % (2 * jnp.pi) - jnp.pi
    return jnp.stack([metrics["x_des"] - metrics["x"], metrics["xdot_des"] - metrics["xdot"],
                      -metrics["theta"], yaw_err], axis=-1)


def accumulate(acc: RunningErrors, metrics: dict, reward, done) -> RunningErrors:
    """Add one tick: counted only while the trial has not fallen before this tick."""
    alive = 1.0 - acc.fell
    err = errors_of(metrics)
    return RunningErrors(
        sq=acc.sq + alive[..., None] * err**2,
        alive_ticks=acc.alive_ticks + alive,
        fell=jnp.maximum(acc.fell, done * alive),
        ret=acc.ret + alive * reward,
    )


class TrialMetrics(NamedTuple):
    rmse: np.ndarray  # (..., 4) per trial
    fell: np.ndarray  # (...,) 1 if the trial fell
    lasted: np.ndarray  # (...,) fraction of the episode lasted
    ret: np.ndarray  # (...,) return while alive


def finalize(acc: RunningErrors, episode_steps: int) -> TrialMetrics:
    n = np.maximum(np.asarray(acc.alive_ticks), 1.0)
    rmse = np.sqrt(np.asarray(acc.sq) / n[..., None])
    lasted = np.asarray(acc.alive_ticks) / float(episode_steps)
    return TrialMetrics(rmse, np.asarray(acc.fell), np.clip(lasted, 0.0, 1.0), np.asarray(acc.ret))


def summarize(tm: TrialMetrics, commands_yaw: bool) -> dict:
    """Mean over the last axis (trials): the JSON fields of ``hlmc eval``."""
    names = CHANNELS if commands_yaw else CHANNELS[:3]
    rmse = {n: float(np.mean(tm.rmse[..., i])) for i, n in enumerate(names)}
    return {"rmse": rmse, "fell": int(np.sum(tm.fell)), "lasted": float(np.mean(tm.lasted)),
            "return": float(np.mean(tm.ret))}


def rmse_numpy(err: np.ndarray) -> float:
    """Plain RMSE of a 1-D error signal (the reference the tests check against)."""
    return float(np.sqrt(np.mean(np.square(err))))
