"""The LQR of the linearized WIP model (python-control), and the paper's gain.

Gains use python-control's convention u = -K (q - q_des) on q = [x_w, theta, xdot_w,
thetadot] in the sign convention of :mod:`hybrid_lmc_jax.control.wip`, with u in newtons
(total wheel torque u * r).

The default gain is the paper's K = [-100, -315, -40, -40] (Section II-A). It is not an
exact LQR solution of eq. (1) for a diagonal Q; :data:`DEFAULT_Q`, :data:`DEFAULT_R` are
the weights :func:`lqr_gain` uses when asked for a gain: Q = diag(1e4, 1e4, 1e3, 1e2),
R = 1 give K = [-100, -387, -85, -62], the same position gain and the same signs as the
paper's, with stiffer pitch and velocity terms.
"""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import scipy.linalg

from hybrid_lmc_jax.control.wip import TABLE1, WIPParams, linearize

PAPER_K = (-100.0, -315.0, -40.0, -40.0)
DEFAULT_Q = (1e4, 1e4, 1e3, 1e2)
DEFAULT_R = 1.0


def _qr(q, r):
    qm = np.diag(np.asarray(q, dtype=np.float64)) if np.ndim(q) == 1 else np.asarray(q, float)
    rm = np.atleast_2d(np.asarray(r, dtype=np.float64))
    if qm.shape != (4, 4):
        raise ValueError(f"Q must have 4 diagonal entries (or be 4x4), got shape {np.shape(q)}")
    if not np.all(np.isfinite(qm)) or np.any(np.linalg.eigvalsh((qm + qm.T) / 2) < 0):
        raise ValueError("Q must be finite and positive semi-definite")
    if rm.shape != (1, 1) or not np.isfinite(rm[0, 0]) or rm[0, 0] <= 0:
        raise ValueError(f"R must be one positive number, got {r!r}")
    return qm, rm


def lqr_gain(q=DEFAULT_Q, r=DEFAULT_R, p: WIPParams = TABLE1) -> np.ndarray:
    """K (4,) from python-control's ``lqr`` on the linearized eq. (1)."""
    a, b = linearize(p)
    qm, rm = _qr(q, r)
    k, _, _ = control.lqr(a, b, qm, rm)
    return np.asarray(k, dtype=np.float64).reshape(4)


def care_gain(q=DEFAULT_Q, r=DEFAULT_R, p: WIPParams = TABLE1) -> np.ndarray:
    """The same gain from scipy's continuous-time algebraic Riccati solver: K = R^-1 B^T P."""
    a, b = linearize(p)
    qm, rm = _qr(q, r)
    pm = scipy.linalg.solve_continuous_are(a, b, qm, rm)
    return np.linalg.solve(rm, b.T @ pm).reshape(4)


def closed_loop_eigs(k, p: WIPParams = TABLE1, torque_reaction: bool = False) -> np.ndarray:
    """Eigenvalues of A - B K, the linearized closed loop under u = -K q."""
    a, b = linearize(p, torque_reaction)
    k = np.asarray(k, dtype=np.float64).reshape(1, 4)
    return np.linalg.eigvals(a - b @ k)


@dataclasses.dataclass(frozen=True)
class GainReport:
    gain: tuple[float, float, float, float]
    eigenvalues: tuple[complex, ...]
    max_real: float
    stable: bool
    source: str

    def as_json(self) -> dict:
        return {
            "gain": list(self.gain),
            "eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
            "max_real_part": self.max_real,
            "stable": self.stable,
            "source": self.source,
            "convention": "u = -K (q - q_des), q = [x_w, theta, xdot_w, thetadot], "
            "theta > 0 leaning forward, u in N (wheel torque u*r)",
        }


def report(k, source: str = "given", p: WIPParams = TABLE1) -> GainReport:
    k = np.asarray(k, dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(k)):
        raise ValueError("LQR gains must be finite numbers")
    ev = closed_loop_eigs(k, p)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    mr = float(np.max(ev.real))
    return GainReport(tuple(float(x) for x in k), tuple(complex(e) for e in ev), mr, mr < 0, source)
