"""Physical parameters of SATYRR: Table I of the paper and the cases of Table II.

Table I gives the robot as the paper's WIP model sees it. The four quantities that the
paper varies (Table II, "Model Settings (Mass, Gear ratio, Friction, CoM)") are held in
:class:`PhysicalParams`, a frozen, validated dataclass. Their reading (DESIGN.md):

* ``mass``     the upper-body (torso) link's mass in kg. Table I's m0 = 6.8 kg is the whole
               body above the wheels, so with the nominal torso of 4.05 kg the legs weigh
               6.8 - 4.05 = 2.75 kg.
* ``gear``     a scale on the wheel actuators' gear: the wheels receive ``gear`` times the
               commanded torque.
* ``friction`` a scale on the wheel-floor sliding friction coefficient (nominal 1.0).
* ``com``      a shift of the torso's centre of mass in metres, along the torso's own
               vertical axis. A forward shift of 0.12 m would need a 23 degree lean to
               balance, which the paper's LQR pitch RMSE (about 0.04 rad) rules out.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

# --- Table I of the paper (SATYRR specification) ------------------------------------
M0 = 6.8  # kg, mass of the whole body above the wheels (WIP lumped body)
I0 = 0.16  # kg m^2, pitch inertia of that body about its CoM
M_W = 0.4297  # kg, wheel mass (eq. (1) lumps both wheels: each MJCF wheel gets half)
L = 0.28  # m, CoM height of the lumped body above the wheel axle
R_WHEEL = 0.06  # m, wheel radius r
H_HIP = 0.26  # m, h: leg length, axle to hip (where the torso's slide joint sits)
I_W = 0.00278  # kg m^2, wheel spin inertia (both wheels lumped, as in eq. (1))
L_SINE = 0.15  # m, L_sine of Table I (leg link length; not needed by the WIP model)
W_TRACK = 0.22  # m, w: track width, distance between the wheels
GRAVITY = 9.81  # m/s^2

# Nominal torso mass of Table II's case 1 ("Normal"), the legs carry the rest of m0.
TORSO_MASS_NOMINAL = 4.05
LEGS_MASS = M0 - TORSO_MASS_NOMINAL


@dataclasses.dataclass(frozen=True)
class Range:
    lo: float
    hi: float
    unit: str
    lo_open: bool = False

    def contains(self, v: float) -> bool:
        above = v > self.lo if self.lo_open else v >= self.lo
        return above and v <= self.hi

    def describe(self) -> str:
        left = "(" if self.lo_open else "["
        return f"{left}{self.lo:g}, {self.hi:g}] {self.unit}".rstrip()


# Allowed ranges. Wide enough for any sweep a researcher would run on this robot, narrow
# enough to reject typos (a torso of 405 kg, a negative gear) before they reach MuJoCo.
RANGES: dict[str, Range] = {
    "mass": Range(0.0, 60.0, "kg", lo_open=True),
    "gear": Range(0.0, 5.0, "", lo_open=True),
    "friction": Range(0.0, 5.0, "", lo_open=True),
    "com": Range(-0.3, 0.3, "m"),
}


@dataclasses.dataclass(frozen=True)
class PhysicalParams:
    """One physical case of the robot (Table II's "Model Settings")."""

    mass: float = TORSO_MASS_NOMINAL
    gear: float = 1.0
    friction: float = 1.0
    com: float = 0.0

    def __post_init__(self):
        for name, rng in RANGES.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ValueError(f"{name} must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}; allowed range {rng.describe()}")
            if not rng.contains(v):
                raise ValueError(f"{name}={v:g} is out of range; allowed range {rng.describe()}")
            object.__setattr__(self, name, v)

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.mass, self.gear, self.friction, self.com)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


# Table II's three cases (mass, gear ratio, friction, CoM).
CASES: dict[str, PhysicalParams] = {
    "case1": PhysicalParams(4.05, 1.0, 1.0, 0.0),
    "case2": PhysicalParams(8.05, 1.3, 1.3, 0.12),
    "case3": PhysicalParams(14.05, 0.9, 1.1, -0.12),
}
CASE_ALIASES = {"1": "case1", "2": "case2", "3": "case3", "normal": "case1"}


def get_case(name: str) -> PhysicalParams:
    """Look up a case of Table II by name: ``case1``/``1``/``normal``, ``case2``, ``case3``."""
    key = str(name).strip().lower().replace(" ", "").replace("_", "")
    key = CASE_ALIASES.get(key, key)
    if key not in CASES:
        raise ValueError(f"unknown case {name!r}; choose one of {', '.join(CASES)}")
    return CASES[key]


class ParamBatch(NamedTuple):
    """A batch of physical parameter sets as arrays of shape (N,), one field each.

    This is the form the simulator consumes (it is a pytree, so it vmaps); build it with
    :func:`stack_params` from validated :class:`PhysicalParams`.
    """

    mass: np.ndarray
    gear: np.ndarray
    friction: np.ndarray
    com: np.ndarray


def stack_params(params: list[PhysicalParams] | tuple[PhysicalParams, ...]) -> ParamBatch:
    if len(params) == 0:
        raise ValueError("need at least one parameter set")
    cols = np.array([p.as_tuple() for p in params], dtype=np.float32)
    return ParamBatch(*[cols[:, i] for i in range(4)])


def nominal_batch(n: int = 1) -> ParamBatch:
    return stack_params([PhysicalParams()] * n)
