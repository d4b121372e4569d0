"""Model-based control: eq. (1), its LQR, the yaw and height PD loops (pure functions)."""

from hybrid_lmc_jax.control.controller import (
    Desired,
    Gains,
    WheelTorques,
    controller,
    default_gains,
    desired,
    height_force,
    lqr_force,
    lqr_torque,
    split_wheels,
)
from hybrid_lmc_jax.control.lqr import (
    DEFAULT_Q,
    DEFAULT_R,
    PAPER_K,
    care_gain,
    closed_loop_eigs,
    lqr_gain,
    report,
)
from hybrid_lmc_jax.control.pd import height_pd, pd, wrap_angle, yaw_pd
from hybrid_lmc_jax.control.wip import TABLE1, WIPParams, analytic_ab, linearize, wip_dynamics

__all__ = [
    "DEFAULT_Q", "DEFAULT_R", "PAPER_K", "TABLE1", "Desired", "Gains", "WIPParams",
    "WheelTorques", "analytic_ab", "care_gain", "closed_loop_eigs", "controller",
    "default_gains", "desired", "height_force", "height_pd", "linearize", "lqr_force",
    "lqr_gain", "lqr_torque", "pd", "report", "split_wheels", "wip_dynamics", "wrap_angle",
    "yaw_pd",
]
