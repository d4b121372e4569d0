"""PD loops for yaw and body height, beside the LQR (Section II-A: "For regulating yaw
motion and the height of the robot conventional PD controllers are used")."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hybrid_lmc_jax.robot import params as P


def pd(error: jax.Array, error_rate: jax.Array, kp: jax.Array, kd: jax.Array) -> jax.Array:
    """kp * e + kd * de/dt."""
    return kp * error + kd * error_rate


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angle wrapped to [-pi, pi)."""
    return (a + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def yaw_pd(yaw, yawdot, yaw_des, yawdot_des, kp, kd) -> jax.Array:
    """Differential wheel torque tau_psi (N m): the right wheel gets +tau_psi, the left
    -tau_psi, which turns the robot counter-clockwise (yaw torque tau_psi * w / r)."""
    return pd(wrap_angle(yaw_des - yaw), yawdot_des - yawdot, kp, kd)


def height_pd(height, heightdot, height_des, kp, kd, torso_mass=P.TORSO_MASS_NOMINAL) -> jax.Array:
    """Force on the torso's slide joint (N): PD on the height error plus the nominal
    torso's weight as feed-forward. Runs at the physics rate, as a joint servo would."""
    return pd(height_des - height, -heightdot, kp, kd) + torso_mass * P.GRAVITY
