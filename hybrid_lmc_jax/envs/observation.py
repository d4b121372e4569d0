"""The observation s in R^15 of the paper's "Training Details", and the ablation masks.

    s^k = < q^k, tau^{k-1}, C^k, Theta^k >
    q^k         = x_w, theta, xdot_w, thetadot                           (4)
    tau^{k-1}   = tau_LQR, tau_phi, tau_c applied at the previous tick    (3, N m)
    C^k         = C_x = x_des, C_theta = theta_des (= 0)                  (2)
    Theta_xe    = x_des - x_w at ticks k-2, k-1, k                        (3)
    Theta_xdot  = xdot_w at ticks k-2, k-1, k                             (3)

Table III's ablations drop the history Theta (9 entries left), the previous torques
tau^{k-1} (12 left), or both (6 left).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

OBS_NAMES = (
    "x", "theta", "xdot", "thetadot",
    "tau_lqr_prev", "tau_phi_prev", "tau_c_prev",
    "x_des", "theta_des",
    "x_err_tm2", "x_err_tm1", "x_err_t",
    "xdot_tm2", "xdot_tm1", "xdot_t",
)
_TORQUES = (4, 5, 6)
_HISTORY = (9, 10, 11, 12, 13, 14)

MASKS: dict[str, tuple[int, ...]] = {
    "full": tuple(range(15)),
    "no_history": tuple(i for i in range(15) if i not in _HISTORY),
    "no_torques": tuple(i for i in range(15) if i not in _TORQUES),
    "no_both": tuple(i for i in range(15) if i not in _HISTORY + _TORQUES),
}


def mask_indices(name: str) -> np.ndarray:
    if name not in MASKS:
        raise ValueError(f"unknown observation mask {name!r}; choose one of {', '.join(MASKS)}")
    return np.asarray(MASKS[name], dtype=np.int32)


def push(history: jax.Array, value: jax.Array) -> jax.Array:
    """Shift a (3,) history [v_{k-2}, v_{k-1}, v_k] by one tick: drop the oldest."""
    return jnp.concatenate([history[1:], jnp.reshape(value, (1,))])


def full_observation(q: jax.Array, prev_tau: jax.Array, x_des: jax.Array,
                     x_err_hist: jax.Array, xdot_hist: jax.Array) -> jax.Array:
    """The 15 entries of s^k in the order of :data:`OBS_NAMES`."""
    c = jnp.stack([x_des, jnp.zeros_like(x_des)])
    return jnp.concatenate([q, prev_tau, c, x_err_hist, xdot_hist]).astype(jnp.float32)
