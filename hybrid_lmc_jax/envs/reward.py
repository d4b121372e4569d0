"""Eq. (6): the reward of the paper.

    R = - || K e ||_2 + 1(|err x| < 1) 1(|err theta| < 0.35)
        + 1(|err x| < |err' x|) 1(|err theta| < |err' theta|)

with err x = x_des(t) - x_w(t), err theta = 0 - theta(t), err' y = y_des(t) - y(t-1) (the
previous tick's value against the current target), e = [err x, err theta] and
K = [0.1, 0.1].

Reading of the ambiguous norm "K ||e||_2" with a vector K: the *weighted* Euclidean norm
|| diag(K) e ||_2 = sqrt((0.1 err_x)^2 + (0.1 err_theta)^2). With equal weights this is
0.1 ||e||_2, which is also what the scalar reading gives; the weighted form keeps the two
weights separately configurable. The same reading is used for every method.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

REWARD_K = (0.1, 0.1)
POSITION_BAND = 1.0  # m, first indicator
PITCH_BAND = 0.35  # rad, first indicator


REWARD_TERMS = ("tracking", "in_band", "improving")
"""Eq. (6)'s three terms, in the order :func:`reward_terms_eq6` returns them."""


def reward_terms_eq6(x_des, x, theta, x_prev, theta_prev, k=REWARD_K
                     ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Eq. (6)'s terms for one tick, float32: (tracking -|| diag(K) e ||_2, the in-band
    indicator, the "improving" indicator); :func:`reward_eq6` is their sum."""
    ex, eth = x_des - x, -theta
    ex_prev, eth_prev = x_des - x_prev, -theta_prev
    tracking = -jnp.sqrt((k[0] * ex) ** 2 + (k[1] * eth) ** 2)
    in_band = (jnp.abs(ex) < POSITION_BAND) & (jnp.abs(eth) < PITCH_BAND)
    improving = (jnp.abs(ex) < jnp.abs(ex_prev)) & (jnp.abs(eth) < jnp.abs(eth_prev))
    return tracking, in_band.astype(jnp.float32), improving.astype(jnp.float32)


def reward_eq6(x_des, x, theta, x_prev, theta_prev, k=REWARD_K) -> jax.Array:
    """Eq. (6) for one tick; all arguments are scalars (or broadcast together)."""
    tracking, in_band, improving = reward_terms_eq6(x_des, x, theta, x_prev, theta_prev, k)
    return tracking + in_band + improving
