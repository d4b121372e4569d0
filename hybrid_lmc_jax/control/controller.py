"""The full model-based controller: LQR on the WIP state plus the yaw PD, as wheel torques.

    tau_LQR  = r * u,   u = -K (q - q_des)                    (total wheel torque, N m)
    tau_c    = tau_LQR + tau_extra                             (eq. (2) when tau_extra = tau_phi)
    left     = tau_c / 2 - tau_psi,   right = tau_c / 2 + tau_psi

All functions are pure and work under ``jit`` and ``vmap`` (every argument may carry a
batch axis, including the gains).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax.control.lqr import PAPER_K
from hybrid_lmc_jax.control.pd import height_pd, yaw_pd
from hybrid_lmc_jax.robot import params as P


class Gains(NamedTuple):
    """Gains of the model-based controller (a pytree: can be batched and traced).

    K: LQR gain (4,), python-control convention, u in N (default: the paper's).
    kp_yaw, kd_yaw: yaw PD, N m/rad and N m s/rad of differential wheel torque. With the
        robot's yaw inertia of about 0.04 kg m^2 and yaw torque = 3.67 tau_psi, these give
        a 9.6 rad/s loop, damping ratio 0.9.
    kp_height, kd_height: height PD on the torso slide, N/m and N s/m (35 rad/s,
        damping ratio 1 for the nominal 4.05 kg torso; runs at the physics rate).
    """

    K: jax.Array
    kp_yaw: jax.Array
    kd_yaw: jax.Array
    kp_height: jax.Array
    kd_height: jax.Array


def default_gains(K=PAPER_K) -> Gains:
    k = np.asarray(K, dtype=np.float32).reshape(4)
    f = np.float32
    return Gains(jnp.asarray(k), f(1.0), f(0.2), f(5000.0), f(285.0))


class Desired(NamedTuple):
    q: jax.Array  # q_des = [x_des, theta_des, xdot_des, thetadot_des] (4,)
    yaw: jax.Array
    yawdot: jax.Array
    height: jax.Array


def desired(x=0.0, xdot=0.0, yaw=0.0, yawdot=0.0, height=0.0) -> Desired:
    z = jnp.zeros((), jnp.float32)
    q = jnp.stack([jnp.asarray(x, jnp.float32), z, jnp.asarray(xdot, jnp.float32), z])
    return Desired(q, jnp.asarray(yaw, jnp.float32), jnp.asarray(yawdot, jnp.float32),
                   jnp.asarray(height, jnp.float32))


def lqr_force(q: jax.Array, q_des: jax.Array, K: jax.Array) -> jax.Array:
    """u = -K (q - q_des) in N (Section II-A)."""
    return -jnp.sum(K * (q - q_des), axis=-1)


def lqr_torque(q: jax.Array, q_des: jax.Array, K: jax.Array) -> jax.Array:
    """tau_LQR = r u, the total wheel torque of the LQR in N m."""
    return P.R_WHEEL * lqr_force(q, q_des, K)


class WheelTorques(NamedTuple):
    left: jax.Array
    right: jax.Array
    tau_lqr: jax.Array  # N m, LQR part of the total
    tau_c: jax.Array  # N m, total wheel torque executed (before the yaw split)
    tau_yaw: jax.Array  # N m, differential (yaw PD) torque


def split_wheels(tau_c: jax.Array, tau_yaw: jax.Array) -> tuple[jax.Array, jax.Array]:
    return 0.5 * tau_c - tau_yaw, 0.5 * tau_c + tau_yaw


def controller(meas, des: Desired, gains: Gains, tau_extra=0.0, use_lqr=True) -> WheelTorques:
    """(measurement, desired state, gains) -> wheel torques.

    ``meas`` is a :class:`hybrid_lmc_jax.robot.Measurement`; ``tau_extra`` is a learned
    torque added to (``use_lqr=True``, residual, eq. (2)) or replacing (``use_lqr=False``)
    the LQR's.
    """
    tau_lqr = lqr_torque(meas.q, des.q, gains.K)
    tau_c = jnp.where(use_lqr, tau_lqr, 0.0) + tau_extra
    tau_yaw = yaw_pd(meas.yaw, meas.yawdot, des.yaw, des.yawdot, gains.kp_yaw, gains.kd_yaw)
    left, right = split_wheels(tau_c, tau_yaw)
    return WheelTorques(left, right, tau_lqr, tau_c, tau_yaw)


def height_force(meas, des: Desired, gains: Gains) -> jax.Array:
    return height_pd(meas.height, meas.heightdot, des.height, gains.kp_height, gains.kd_height)
