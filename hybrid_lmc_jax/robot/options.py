"""Simulation options of the robot model, shared by both plants (``satyrr`` and ``wip``)."""

from __future__ import annotations

import dataclasses

PLANTS = ("satyrr", "wip")
SOLVERS = ("Newton", "CG")  # MJX's (it has no PGS)
# MJCF <flag> names that SimOptions.disable may switch off (MJX supports each)
DISABLE_FLAGS = ("constraint", "equality", "frictionloss", "limit", "contact", "spring",
                 "damper", "gravity", "clampctrl", "warmstart", "actuation", "refsafe",
                 "sensor", "eulerdamp", "filterparent")


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """MuJoCo options of the SATYRR model. Defaults are chosen for MJX speed.

    plant: ``satyrr`` (default) the multi-body robot: two-link legs with a knee, a hip,
        a torso whose CoM is off the axle-hip line (:mod:`hybrid_lmc_jax.robot.satyrr`);
        ``wip`` the robot as its own reduced-order model: a rigid rod from axle to hip, the
        torso on a height slide, every CoM on the axle-hip line
        (:mod:`hybrid_lmc_jax.robot.wip_plant`), so that eq. (1) describes it exactly.
    timestep: physics step in s (2 ms).
    iterations / ls_iterations: constraint solver and line-search iterations. Two
        frictional point contacts converge in a few Newton iterations, and each Newton
        step's line search within 2: MJX runs its line search as a scan of
        ``ls_iterations`` trips, each a full pass under vmap even once converged, so 2
        (8 until 2026-12-24) gives the same trajectories for less work
        (experiments/results/physics_options_lean/: 0.00 % in every cell with the LQR,
        random actions and the pretrained policy, 7e-15 from the 8's in float64).
    solver: the constraint solver, ``Newton`` (MuJoCo's default) or ``CG``.
    disable: MJCF ``<flag>`` names switched off (``DISABLE_FLAGS``), e.g. ``warmstart``;
        none by default. experiments/physics_options.py measures what each costs and
        changes.
    wheel_torque_limit: N m a wheel (a choice: the paper gives none).
    height_force_limit: N on the ``wip`` plant's torso slide (holds a 14 kg torso).
    leg_kp / leg_kv: the ``satyrr`` plant's knee and hip joint servos (MuJoCo position
        actuators: torque = kp (q_target - q) - kv qdot), N m/rad and N m s/rad. kp 1,200
        (3 x the 400 first tried) is what matches the paper's LQR column on its heavy case
        3 (experiments/results/lqr_calibration.md); kv stays 12: at kv 21 (the same
        damping ratio as 400 / 12) MJX and MuJoCo's C engine part by 1e-6 in float64 over
        0.6 s at the 2 ms step (they agree to 1e-14 at kv 12), which grows to 3 % of a 10 s
        trial's RMSE on case 3.
    leg_torque_limit: N m, the knee and hip servos' torque bound.
    leg_actuator_mass: kg of the legs' 2.75 kg that sits at the hip (the hip and knee
        actuators of both legs, the knee driven from there); the links share the rest.
    case_com_axis: how Table II's "CoM" shifts the torso's centre of mass: ``ray``
        (default) rises by ``com`` along the ray from the wheel axle through the torso's
        CoM, so the CoM keeps its angle about the axle (the torso's offset grows with its
        height); ``z`` along the torso's vertical axis, ``y`` lateral, ``x`` forward. See
        experiments/results/lqr_calibration.md for the evidence.
    wheel_damping: viscous damping of the wheel joints in N m s/rad (0: eq. (1) has none).
    friction: nominal wheel-floor sliding friction coefficient; the case's friction scales it.
    """

    timestep: float = 0.002
    iterations: int = 4
    ls_iterations: int = 2
    integrator: str = "implicitfast"
    solver: str = "Newton"
    disable: tuple[str, ...] = ()
    wheel_torque_limit: float = 8.0
    height_force_limit: float = 600.0
    wheel_damping: float = 0.0
    friction: float = 1.0
    plant: str = "satyrr"
    leg_kp: float = 1200.0
    leg_kv: float = 12.0
    leg_torque_limit: float = 80.0
    leg_actuator_mass: float = 2.0
    case_com_axis: str = "ray"

    def __post_init__(self):
        if self.plant not in PLANTS:
            raise ValueError(f"unknown plant {self.plant!r}; choose one of {', '.join(PLANTS)}")
        if self.case_com_axis not in ("x", "y", "z", "ray"):
            raise ValueError(f"case_com_axis must be x, y, z or ray, got "
                             f"{self.case_com_axis!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        bad = [f for f in self.disable if f not in DISABLE_FLAGS]
        if bad or not isinstance(self.disable, tuple):
            raise ValueError(f"disable: a tuple of {', '.join(DISABLE_FLAGS)}; got "
                             f"{self.disable!r}")
        if not (self.leg_kp > 0 and self.leg_kv >= 0 and self.leg_torque_limit > 0):
            raise ValueError("leg_kp and leg_torque_limit must be > 0, leg_kv >= 0")


def option_xml(opts: SimOptions) -> str:
    """The MJCF ``<option>`` element of ``opts`` (both plants and the bench's reference):
    timestep, integrator, solver and its iterations, and a ``<flag>`` child for what
    ``disable`` switches off."""
    attrs = (f'timestep="{opts.timestep:g}" integrator="{opts.integrator}" '
             f'solver="{opts.solver}" iterations="{opts.iterations}" '
             f'ls_iterations="{opts.ls_iterations}"')
    if not opts.disable:
        return f"<option {attrs}/>"
    flags = " ".join(f'{f}="disable"' for f in opts.disable)
    return f"<option {attrs}>\n    <flag {flags}/>\n  </option>"
