"""Eq. (1) of the paper: the wheeled inverted pendulum (WIP) model, and its linearization.

Sign convention (docs/design.md): theta is positive when the torso leans forward and u is the
horizontal force at the wheel contact, forward positive. Eq. (1) as printed has theta of
the opposite sign; with theta -> -theta it reads

    (m0 + m_w + I_w / r^2) xdd_w + m0 L cos(theta) thdd - m0 L sin(theta) thd^2 = u
    (m0 L^2 + I0) thdd + m0 L cos(theta) xdd_w - m0 g L sin(theta)            = 0

In this convention the paper's gain K = [-100, -315, -40, -40] stabilizes the linearized
model (u = -K (q - q_des)); read literally (the printed sign of theta) it does not.
Eq. (1) is in force units: the total wheel torque is u * r.

Eq. (1) leaves out the motor's reaction torque on the body (-u r on the pitch row) that a
real torque-driven WIP has; ``torque_reaction=True`` adds it, for comparing the paper's
model with the simulated robot.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax.robot import params as P


class WIPParams(NamedTuple):
    """Parameters of eq. (1); defaults are Table I."""

    m0: float = P.M0
    m_w: float = P.M_W
    I_w: float = P.I_W
    r: float = P.R_WHEEL
    L: float = P.L
    I0: float = P.I0
    g: float = P.GRAVITY


TABLE1 = WIPParams()


def wip_dynamics(
    q: jax.Array, u: jax.Array, p: WIPParams = TABLE1, torque_reaction: bool = False
) -> jax.Array:
    """Eq. (1): dq/dt for q = [x_w, theta, xdot_w, thetadot] (4,) under force u (scalar)."""
    _, th, _, thd = q[0], q[1], q[2], q[3]
    s, c = jnp.sin(th), jnp.cos(th)
    mx = p.m0 + p.m_w + p.I_w / p.r**2
    j = p.m0 * p.L**2 + p.I0
    mass = jnp.array([[mx, p.m0 * p.L * c], [p.m0 * p.L * c, j]])
    pitch_rhs = p.m0 * p.g * p.L * s - (u * p.r if torque_reaction else 0.0)
    rhs = jnp.stack([u + p.m0 * p.L * s * thd**2, pitch_rhs])
    xdd, thdd = jnp.linalg.solve(mass, rhs)
    return jnp.stack([q[2], thd, xdd, thdd])


def linearize(p: WIPParams = TABLE1, torque_reaction: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A, B of eq. (1) about upright rest (q = 0, u = 0), by automatic differentiation."""
    with jax.enable_x64(True):
        q0 = jnp.zeros(4, dtype=jnp.float64)
        u0 = jnp.zeros((), dtype=jnp.float64)
        a = jax.jacfwd(wip_dynamics, argnums=0)(q0, u0, p, torque_reaction)
        b = jax.jacfwd(wip_dynamics, argnums=1)(q0, u0, p, torque_reaction)
        return np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64).reshape(4, 1)


def analytic_ab(p: WIPParams = TABLE1, torque_reaction: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A, B of eq. (1) about upright rest, worked by hand (the reference for ``linearize``).

    With Mx = m0 + m_w + I_w/r^2, J = m0 L^2 + I0 and det = Mx J - (m0 L)^2:
        xdd  = (J u - m0 L (m0 g L theta - c u r)) / det
        thdd = (Mx (m0 g L theta - c u r) - m0 L u) / det,   c = 1 with torque reaction.
    """
    mx = p.m0 + p.m_w + p.I_w / p.r**2
    j = p.m0 * p.L**2 + p.I0
    ml = p.m0 * p.L
    det = mx * j - ml**2
    c = p.r if torque_reaction else 0.0
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 1] = -ml * p.m0 * p.g * p.L / det
    a[3, 1] = mx * p.m0 * p.g * p.L / det
    b = np.array([[0.0], [0.0], [(j + ml * c) / det], [(-ml - mx * c) / det]])
    return a, b
