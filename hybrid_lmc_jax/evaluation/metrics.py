"""Tracking metrics of the paper: RMSE of position, velocity and pitch (and yaw where the
task commands it) against the desired values, and, for a trial that falls, the fraction of
the episode it lasted (the paper's numbers in parentheses).

The RMSE of a trial is taken over the ticks it was alive (a fallen robot's tail is not
counted); trial RMSEs are then averaged over trials, as the paper averages 5 trials.
Everything is computed from running sums, so a rollout of any length costs O(batch)
memory: :class:`RunningErrors` is the scan carry, :func:`finalize` turns it into metrics.

A rollout may also carry the learning signals (:class:`Signals`, issue 25): eq. (6)'s
three terms, the executed residual tau_phi, and the policy's fusion quantities of eqs.
(3)-(5), summed over the same alive ticks; :func:`finalize_signals` summarizes them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax.envs.reward import REWARD_TERMS

CHANNELS = ("position", "velocity", "pitch", "yaw")
REWARD_TERM_KEYS = tuple(f"reward_{n}" for n in REWARD_TERMS)
"""The env metrics holding eq. (6)'s three terms (they sum to ``reward``)."""


class Signals(NamedTuple):
    """Per-trial running sums over the alive ticks: eq. (6)'s terms (..., 3) in the order
    of REWARD_TERM_KEYS, the executed residual tau_phi and its square (..., 2), and the
    policy's per-tick fusion quantities {name: (...)} (``policy.fusion_signals``: eq. (3)'s
    w, var_Pi and its two terms; empty for methods without fusion)."""

    terms: jax.Array
    tau_phi: jax.Array
    fusion: dict


class RunningErrors(NamedTuple):
    """Per-trial running sums: squared errors (..., 4), alive ticks, fell flag, return;
    ``signals``: the learning signals when the rollout tracks them, else None."""

    sq: jax.Array
    alive_ticks: jax.Array
    fell: jax.Array
    ret: jax.Array
    signals: Signals | None = None


def init_errors(batch_shape=(), fusion: tuple[str, ...] | None = None) -> RunningErrors:
    """Zero sums; ``fusion``: the names of the fusion signals to track with the learning
    signals (``()``: eq. (6)'s terms and tau_phi only), None: no learning signals."""
    z = jnp.zeros(batch_shape, jnp.float32)
    sig = None if fusion is None else Signals(
        jnp.zeros(batch_shape + (3,), jnp.float32), jnp.zeros(batch_shape + (2,), jnp.float32),
        {k: z for k in fusion})
    return RunningErrors(jnp.zeros(batch_shape + (4,), jnp.float32), z, z, z, sig)


def errors_of(metrics: dict) -> jax.Array:
    """Tracking errors (..., 4) [position, velocity, pitch, yaw] from env metrics."""
    yaw_err = (metrics["yaw_des"] - metrics["yaw"] + jnp.pi) % (2 * jnp.pi) - jnp.pi
    return jnp.stack([metrics["x_des"] - metrics["x"], metrics["xdot_des"] - metrics["xdot"],
                      -metrics["theta"], yaw_err], axis=-1)


def accumulate(acc: RunningErrors, metrics: dict, reward, done,
               fusion: dict | None = None) -> RunningErrors:
    """Add one tick: counted only while the trial has not fallen before this tick.
    ``fusion``: this tick's fusion signals (those ``acc.signals`` tracks)."""
    alive = 1.0 - acc.fell
    err = errors_of(metrics)
    return RunningErrors(
        sq=acc.sq + alive[..., None] * err**2,
        alive_ticks=acc.alive_ticks + alive,
        fell=jnp.maximum(acc.fell, done * alive),
        ret=acc.ret + alive * reward,
        signals=None if acc.signals is None else _add_signals(acc.signals, alive, metrics,
                                                              fusion or {}),
    )


def _add_signals(sig: Signals, alive, metrics: dict, fusion: dict) -> Signals:
    terms = jnp.stack([metrics[k] for k in REWARD_TERM_KEYS], axis=-1)
    tau = jnp.stack([metrics["tau_phi"], jnp.square(metrics["tau_phi"])], axis=-1)
    return Signals(sig.terms + alive[..., None] * terms, sig.tau_phi + alive[..., None] * tau,
                   {k: v + alive * fusion[k] for k, v in sig.fusion.items()})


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


def finalize_signals(acc: RunningErrors) -> dict:
    """The learning signals of one evaluation (trials on every axis; empty without):
    ``reward_tracking`` / ``reward_in_band`` / ``reward_improving``, eq. (6)'s terms
    summed per episode (alive ticks) and averaged over trials (they sum to the mean
    return); ``tau_phi_mean`` / ``tau_phi_std``, the executed residual's mean and spread
    over all alive ticks (N m); and each fusion signal's mean over all alive ticks."""
    sig = acc.signals
    if sig is None:
        return {}
    n = max(float(np.sum(acc.alive_ticks)), 1.0)
    terms = np.asarray(sig.terms, np.float64).reshape(-1, 3).mean(axis=0)
    out = {k: float(v) for k, v in zip(REWARD_TERM_KEYS, terms, strict=True)}
    s1, s2 = np.asarray(sig.tau_phi, np.float64).reshape(-1, 2).sum(axis=0) / n
    out.update(tau_phi_mean=float(s1), tau_phi_std=float(np.sqrt(max(s2 - s1 * s1, 0.0))))
    out.update({k: float(np.sum(np.asarray(v, np.float64)) / n) for k, v in sig.fusion.items()})
    return out


def summarize(tm: TrialMetrics, commands_yaw: bool) -> dict:
    """Mean over the last axis (trials): the JSON fields of ``hlmc eval``."""
    names = CHANNELS if commands_yaw else CHANNELS[:3]
    rmse = {n: float(np.mean(tm.rmse[..., i])) for i, n in enumerate(names)}
    return {"rmse": rmse, "fell": int(np.sum(tm.fell)), "lasted": float(np.mean(tm.lasted)),
            "return": float(np.mean(tm.ret))}


def rmse_numpy(err: np.ndarray) -> float:
    """Plain RMSE of a 1-D error signal (the reference the tests check against)."""
    return float(np.sqrt(np.mean(np.square(err))))
