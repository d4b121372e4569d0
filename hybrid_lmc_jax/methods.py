"""The seven controllers of the paper as one table of (learner, members, fusion).

* ``lqr``         the LQR of eq. (1) with the yaw/height PDs, nothing learned.
* ``ddpg``, ``sac``  model-free: the policy's action is the whole wheel torque.
* ``ddpg_lqr``, ``sac_lqr``  residual RL (Johannink et al.): tau_LQR + policy action, eq. (2).
* ``bcf``         Bayesian controller fusion (Rana et al.): tanh of a sample of the product
                  of the ensemble's moment-matched Gaussian with N(mu_LQR, sigma_H^2);
                  no additive LQR.
* ``hybrid_lmc``  Algorithm 1: tau_LQR + tanh(sample of that product), eqs. (2)-(5).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Method:
    name: str
    learner: str | None  # a key of agents.learners.LEARNERS ("sac", "ddpg"), or None
    members: int  # default ensemble size M
    fusion: str  # "none" | "direct" | "fused"
    lqr_in_loop: bool  # does the env add tau_LQR to the executed torque?

    @property
    def trains(self) -> bool:
        return self.learner is not None


METHODS: dict[str, Method] = {
    "lqr": Method("lqr", None, 0, "none", True),
    "ddpg": Method("ddpg", "ddpg", 1, "direct", False),
    "sac": Method("sac", "sac", 1, "direct", False),
    "ddpg_lqr": Method("ddpg_lqr", "ddpg", 1, "direct", True),
    "sac_lqr": Method("sac_lqr", "sac", 1, "direct", True),
    "bcf": Method("bcf", "sac", 10, "fused", False),
    "hybrid_lmc": Method("hybrid_lmc", "sac", 10, "fused", True),
}
METHOD_NAMES = tuple(METHODS)
TRAINED_METHODS = tuple(n for n, m in METHODS.items() if m.trains)  # all but the LQR


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    return METHODS[name]
