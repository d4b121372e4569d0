"""Physical parameters of SATYRR: Table I of the paper and the cases of Table II.

Table I gives the robot as the paper's WIP model sees it. The four quantities that the
paper varies (Table II, "Model Settings (Mass, Gear ratio, Friction, CoM)") are held in
:class:`PhysicalParams`, a frozen, validated dataclass. Their reading (docs/design.md):

* ``mass``     the upper-body (torso) link's mass in kg. Table I's m0 = 6.8 kg is the whole
               body above the wheels, so with the nominal torso of 4.05 kg the legs weigh
               6.8 - 4.05 = 2.75 kg.
* ``gear``     a scale on the wheel actuators' gear: the wheels receive ``gear`` times the
               commanded torque.
* ``friction`` a scale on the wheel-floor sliding friction coefficient (nominal 1.0).
* ``com``      a rise of the torso's centre of mass in metres, along the ray from the
               wheel axle through it (``SimOptions.case_com_axis="ray"``: the CoM keeps
               its angle about the axle; ``"z"`` reads it along the torso's vertical
               axis). A forward shift of 0.12 m would need a 23 degree lean to balance,
               which the paper's LQR pitch RMSE (about 0.04 rad) rules out
               (experiments/results/lqr_calibration.md compares the readings).

A fifth physical parameter is the robot's own, not a case's:

* ``torso_com_x`` the horizontal offset (m, forward positive) of the torso's centre of
               mass from the axle-hip line, in the torso's frame. The ``satyrr`` plant's
               value is identified on one cell of the paper's LQR results
               (:data:`PLANT_TORSO_COM_X`, experiments/lqr_calibration.py); the ``wip``
               plant's is 0 (the robot is then exactly eq. (1)'s model).

This module is the one definition of the robot's physical parameters: their names
(:data:`AXES`), allowed ranges, the cases, the batched form the simulator consumes
(:class:`ParamBatch`), the randomization ranges (:class:`ParamRanges`), their bounds
(:func:`bounds`) and the one randomization function (:func:`draw`) that the env, the
trainer, evaluation and sweeps all use.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# --- Table I of the paper (SATYRR specification) ------------------------------------
M0 = 6.8  # kg, mass of the whole body above the wheels (WIP lumped body)
I0 = 0.16  # kg m^2, pitch inertia of that body about its CoM
M_W = 0.4297  # kg, wheel mass (eq. (1) lumps both wheels: each MJCF wheel gets half)
L = 0.28  # m, CoM height of the lumped body above the wheel axle
R_WHEEL = 0.06  # m, wheel radius r
H_HIP = 0.26  # m, h: leg length, axle to hip (where the torso's slide joint sits)
I_W = 0.00278  # kg m^2, wheel spin inertia (both wheels lumped, as in eq. (1))
L_SINE = 0.15  # m, L_sine of Table I: the length of each of a leg's two links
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


# The physical parameters, in the order of every array that carries them.
AXES = ("mass", "gear", "friction", "com", "torso_com_x")

# The torso's horizontal CoM offset of each plant (m, torso frame, forward positive).
# satyrr: identified on Table II's LQR cell Task 1 case 1 (experiments/lqr_calibration.py,
# experiments/results/lqr_calibration.md); wip: on the axle-hip line, as eq. (1) assumes.
PLANT_TORSO_COM_X = {"satyrr": 0.01075, "wip": 0.0}
TORSO_COM_X = PLANT_TORSO_COM_X["satyrr"]

# Allowed ranges. Wide enough for any sweep a researcher would run on this robot, narrow
# enough to reject typos (a torso of 405 kg, a negative gear) before they reach MuJoCo.
RANGES: dict[str, Range] = {
    "mass": Range(0.0, 60.0, "kg", lo_open=True),
    "gear": Range(0.0, 5.0, "", lo_open=True),
    "friction": Range(0.0, 5.0, "", lo_open=True),
    "com": Range(-0.3, 0.3, "m"),
    "torso_com_x": Range(-0.1, 0.1, "m"),
}


def _check(name: str, v) -> float:
    rng = RANGES[name]
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}; allowed range {rng.describe()}")
    if not rng.contains(v):
        raise ValueError(f"{name}={v:g} is out of range; allowed range {rng.describe()}")
    return v


@dataclasses.dataclass(frozen=True)
class PhysicalParams:
    """One physical case of the robot (Table II's "Model Settings" and the robot's own
    torso CoM offset; the default is the ``satyrr`` plant's nominal robot)."""

    mass: float = TORSO_MASS_NOMINAL
    gear: float = 1.0
    friction: float = 1.0
    com: float = 0.0
    torso_com_x: float = TORSO_COM_X

    def __post_init__(self):
        for name in AXES:
            object.__setattr__(self, name, _check(name, getattr(self, name)))

    def as_tuple(self) -> tuple[float, ...]:
        return tuple(getattr(self, n) for n in AXES)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    def case_tuple(self) -> tuple[float, float, float, float]:
        """(mass, gear, friction, CoM): the four numbers of a Table II case."""
        return (self.mass, self.gear, self.friction, self.com)


def plant_torso_com_x(plant: str) -> float:
    if plant not in PLANT_TORSO_COM_X:
        raise ValueError(f"unknown plant {plant!r}; choose one of {', '.join(PLANT_TORSO_COM_X)}")
    return PLANT_TORSO_COM_X[plant]


def nominal(plant: str = "satyrr") -> PhysicalParams:
    """The nominal robot of a plant (case 1 with the plant's torso CoM offset)."""
    return PhysicalParams(torso_com_x=plant_torso_com_x(plant))


# Table II's three cases (mass, gear ratio, friction, CoM).
CASE_VALUES: dict[str, tuple[float, float, float, float]] = {
    "case1": (4.05, 1.0, 1.0, 0.0),
    "case2": (8.05, 1.3, 1.3, 0.12),
    "case3": (14.05, 0.9, 1.1, -0.12),
}
CASES: dict[str, PhysicalParams] = {k: PhysicalParams(*v) for k, v in CASE_VALUES.items()}
CASE_ALIASES = {"1": "case1", "2": "case2", "3": "case3", "normal": "case1"}


def get_case(name: str, plant: str = "satyrr") -> PhysicalParams:
    """A case of Table II by name (``case1``/``1``/``normal``, ``case2``, ``case3``) on a
    plant (its torso CoM offset)."""
    key = str(name).strip().lower().replace(" ", "").replace("_", "")
    key = CASE_ALIASES.get(key, key)
    if key not in CASE_VALUES:
        raise ValueError(f"unknown case {name!r}; choose one of {', '.join(CASE_VALUES)}")
    return PhysicalParams(*CASE_VALUES[key], torso_com_x=plant_torso_com_x(plant))


class ParamBatch(NamedTuple):
    """A batch of physical parameter sets as arrays of shape (N,), one field each (or
    scalars for one instance).

    This is the form the simulator consumes (it is a pytree, so it vmaps); build it with
    :func:`stack_params` from validated :class:`PhysicalParams`, or :func:`draw`.
    """

    mass: np.ndarray
    gear: np.ndarray
    friction: np.ndarray
    com: np.ndarray
    torso_com_x: np.ndarray


def stack_params(params: list[PhysicalParams] | tuple[PhysicalParams, ...]) -> ParamBatch:
    if len(params) == 0:
        raise ValueError("need at least one parameter set")
    cols = np.array([p.as_tuple() for p in params], dtype=np.float32)
    return ParamBatch(*[cols[:, i] for i in range(len(AXES))])


def nominal_batch(n: int = 1, plant: str = "satyrr") -> ParamBatch:
    return stack_params([nominal(plant)] * n)


@dataclasses.dataclass(frozen=True)
class ParamRanges:
    """Uniform domain-randomization ranges (lo, hi) of the physical parameters. The
    defaults span Table II's three cases with some margin; ``torso_com_x`` None (default)
    holds the robot's own offset (the env's ``params.torso_com_x``)."""

    mass: tuple[float, float] = (3.0, 15.0)
    gear: tuple[float, float] = (0.8, 1.4)
    friction: tuple[float, float] = (0.6, 1.5)
    com: tuple[float, float] = (-0.15, 0.15)
    torso_com_x: tuple[float, float] | None = None

    def __post_init__(self):
        for name in AXES:
            rng = getattr(self, name)
            if rng is None:
                continue
            lo, hi = rng
            if not lo <= hi:
                raise ValueError(f"{name} range ({lo}, {hi}) must have lo <= hi")
            _check(name, lo)
            _check(name, hi)


def bounds(params: PhysicalParams, ranges: ParamRanges | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), float32 arrays over :data:`AXES`: ``params`` itself (lo = hi) without
    ``ranges``, else the ranges, with ``params``' value on an axis whose range is None."""
    fixed = np.asarray(params.as_tuple(), np.float32)
    if ranges is None:
        return fixed, fixed.copy()
    lo, hi = fixed.copy(), fixed.copy()
    for i, name in enumerate(AXES):
        rng = getattr(ranges, name)
        if rng is not None:
            lo[i], hi[i] = rng
    return lo, hi


def draw(key, lo, hi, n: int | None = None) -> ParamBatch:
    """Physical parameters drawn uniformly in [lo, hi] (arrays over :data:`AXES`): one set
    (scalars) for ``n`` None, else ``n`` sets ((n,) arrays). Pure, jit/vmap-able; the one
    randomization function of the package."""
    lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    shape = (len(AXES),) if n is None else (n, len(AXES))
    p = lo + (hi - lo) * jax.random.uniform(key, shape)
    return ParamBatch(*(p[..., i] for i in range(len(AXES))))


def as_batch(params: list[PhysicalParams] | tuple[PhysicalParams, ...]) -> ParamBatch:
    """Validated parameter sets as a ParamBatch of jax arrays (for ``vmap(reset_with)``)."""
    return ParamBatch(*(jnp.asarray(a) for a in stack_params(params)))
