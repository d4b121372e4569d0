"""The seven controllers of the paper as one table of (learner, members, fusion).

* ``lqr``         the LQR of eq. (1) with the yaw/height PDs, nothing learned.
* ``ddpg``, ``sac``  model-free: the policy's action is the whole wheel torque.
* ``ddpg_lqr``, ``sac_lqr``  residual RL (Johannink et al.): tau_LQR + policy action, eq. (2).
* ``bcf``         Bayesian controller fusion (Rana et al.): tanh of a sample of the product
                  of the ensemble's moment-matched Gaussian with N(mu_LQR, sigma_H^2);
                  no additive LQR.
* ``hybrid_lmc``  Algorithm 1: tau_LQR + tanh(sample of that product), eqs. (2)-(5).

The LQR is this module's; every other method is its learner's (the rows' ``methods`` in
:mod:`hybrid_lmc_jax.agents.learners`), and the table orders them as above: by fusion
(none, direct, fused), without the LQR in the loop before with it, then by name.
"""

from __future__ import annotations

import dataclasses

from hybrid_lmc_jax.agents.learners import LEARNERS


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


_FUSIONS = ("none", "direct", "fused")


def _table() -> dict[str, Method]:
    """The LQR and the learners' methods, in the module docstring's order."""
    rows = [Method("lqr", None, 0, "none", True)]
    rows += [Method(name, learner.name, *shape)
             for learner in LEARNERS.values() for name, *shape in learner.methods]
    rows.sort(key=lambda m: (_FUSIONS.index(m.fusion), m.lqr_in_loop, m.name))
    table = {m.name: m for m in rows}
    if len(table) < len(rows):
        raise ValueError(f"two methods of one name in {[m.name for m in rows]}")
    return table


METHODS: dict[str, Method] = _table()
METHOD_NAMES = tuple(METHODS)
TRAINED_METHODS = tuple(n for n, m in METHODS.items() if m.trains)  # all but the LQR
FUSED_METHODS = tuple(n for n, m in METHODS.items() if m.fusion == "fused")  # bcf, hybrid_lmc


def in_words(names, last: str = "or") -> str:
    """``"a, b or c"``: names as the help texts and messages list them (``last``: the word
    before the last name)."""
    *head, tail = names
    return f"{', '.join(head)} {last} {tail}" if head else tail


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    return METHODS[name]
