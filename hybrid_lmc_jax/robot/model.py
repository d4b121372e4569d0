"""The one module that talks to MuJoCo and MJX.

:class:`Satyrr` compiles the MJCF of the chosen plant (``SimOptions.plant``: ``satyrr``,
the multi-body robot of :mod:`hybrid_lmc_jax.robot.satyrr`, or ``wip``, the robot as its
own reduced-order model, :mod:`hybrid_lmc_jax.robot.wip_plant`), puts it on the device as
an ``mjx.Model``, and offers pure functions over it:

* :meth:`Satyrr.apply_params` - one physical parameter set written into the model
  (mass, gear, friction, CoM, torso CoM offset); pure, so it runs under ``jit`` and ``vmap`` and inside an
  env step, which is how every env instance carries its own robot without recompiling;
* :meth:`Satyrr.batch_model` - a batch of parameter sets as one batched ``mjx.Model``
  plus its ``vmap`` in_axes (only the changed fields are batched);
* :meth:`Satyrr.init_data`, :meth:`Satyrr.step`, :meth:`Satyrr.measure` - initial state,
  one physics step, and the robot's measurements (what its encoders and IMU report).

Measurement conventions (docs/design.md): pitch ``theta`` is positive when the torso leans
forward (rotation about the world +y axis takes +z towards +x), read by the torso's IMU;
``x_w`` is the traversed distance as a robot computes it from its encoders and IMU,
``x_w = r * (mean wheel joint angle + shin pitch)``, the wheels' absolute roll times the
radius, the shin's pitch being the IMU's less the knee and hip encoders (on the ``wip``
plant the legs and the torso share one pitch); yaw is the heading about +z,
counter-clockwise positive.

The one place where MuJoCo's arrays are read is :func:`measure_arrays` (``jax.numpy``
or ``numpy``, so the MuJoCo-C engine of :mod:`hybrid_lmc_jax.evaluation.mujoco_engine`
measures with the same formulas).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx  # noqa: E402  (imported quietly by hybrid_lmc_jax/__init__)

from hybrid_lmc_jax.robot import params as P
from hybrid_lmc_jax.robot import satyrr, small_linalg, solver_loop, wip_plant
from hybrid_lmc_jax.robot.options import SimOptions

small_linalg.install()  # MJX's small factorisations and solves as array ops (its docstring)
solver_loop.install()  # MJX's solver loop as HLMC_SOLVER_LOOP picks (its docstring)


class Measurement(NamedTuple):
    """What the robot measures, in SI units (see the module docstring for signs)."""

    x: jax.Array  # traversed position x_w (m)
    theta: jax.Array  # torso (IMU) pitch (rad), forward lean positive
    xdot: jax.Array  # m/s
    thetadot: jax.Array  # rad/s
    yaw: jax.Array  # rad, CCW positive
    yawdot: jax.Array  # rad/s
    height: jax.Array  # hip height above its nominal (m)
    heightdot: jax.Array  # m/s

    @property
    def q(self) -> jax.Array:
        """The WIP state q = [x_w, theta, xdot_w, thetadot]."""
        return jnp.stack([self.x, self.theta, self.xdot, self.thetadot], axis=-1)


@dataclasses.dataclass(frozen=True)
class Indices:
    """Static addresses into qpos / qvel / ctrl / model arrays. The leg entries are the
    plant's: the torso slide ``height`` (wip) or the ``knee`` and ``hip`` hinges
    (satyrr); -1 where a plant has no such joint."""

    plant: str
    qpos_quat: int
    qvel_ang: int
    qpos_wheel_l: int
    qpos_wheel_r: int
    qvel_wheel_l: int
    qvel_wheel_r: int
    qpos_legs: tuple[int, ...]  # (height,) or (knee, hip)
    qvel_legs: tuple[int, ...]
    body_torso: int
    torso_chain: tuple[int, ...]  # the torso and every body above it, world included
    act_wheel_l: int
    act_wheel_r: int
    act_legs: tuple[int, ...]  # (height,) or (knee, hip)
    pairs: tuple[int, ...]
    geom_torso: int


def _indices(m: mujoco.MjModel, plant: str) -> Indices:
    def jid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

    def aid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

    legs = ("height",) if plant == "wip" else ("knee", "hip")
    root = jid("root")
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    chain, b = [], torso
    while b > 0:
        chain.append(b)
        b = int(m.body_parentid[b])
    return Indices(
        plant=plant,
        qpos_quat=int(m.jnt_qposadr[root]) + 3,
        qvel_ang=int(m.jnt_dofadr[root]) + 3,
        qpos_wheel_l=int(m.jnt_qposadr[jid("wheel_left")]),
        qpos_wheel_r=int(m.jnt_qposadr[jid("wheel_right")]),
        qvel_wheel_l=int(m.jnt_dofadr[jid("wheel_left")]),
        qvel_wheel_r=int(m.jnt_dofadr[jid("wheel_right")]),
        qpos_legs=tuple(int(m.jnt_qposadr[jid(n)]) for n in legs),
        qvel_legs=tuple(int(m.jnt_dofadr[jid(n)]) for n in legs),
        body_torso=torso,
        torso_chain=tuple(chain + [0]),
        act_wheel_l=aid("wheel_left"),
        act_wheel_r=aid("wheel_right"),
        act_legs=tuple(aid(n) for n in legs),
        pairs=tuple(range(m.npair)),
        geom_torso=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "torso"),
    )


def quat_to_rpy(quat, xp=jnp):
    """Roll, pitch, yaw (ZYX Euler, R = Rz(yaw) Ry(pitch) Rx(roll)) of a (w, x, y, z) quaternion."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    roll = xp.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = xp.arcsin(xp.clip(2.0 * (w * y - x * z), -1.0, 1.0))
    yaw = xp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _pitch_yaw_rates(roll, pitch, omega, xp):
    """Pitch and yaw rates from a body's angular velocity in its own frame."""
    wx, wy, wz = omega
    pitchdot = wy * xp.cos(roll) - wz * xp.sin(roll)
    yawdot = (wy * xp.sin(roll) + wz * xp.cos(roll)) / xp.cos(pitch)
    return pitchdot, yawdot


def _turn_about_y(quat, omega, a, adot, xp):
    """The quaternion and body-frame angular velocity of a body that sits on a chain of
    hinges about the parent's y axis, turned by their sum ``a`` (rate ``adot``)."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    c, s = xp.cos(a / 2.0), xp.sin(a / 2.0)  # q (x) (c, 0, s, 0)
    turned = xp.stack([w * c - y * s, x * c - z * s, w * s + y * c, z * c + x * s], axis=-1)
    ca, sa = xp.cos(a), xp.sin(a)
    wx, wy, wz = omega
    return turned, (ca * wx - sa * wz, wy + adot, sa * wx + ca * wz)


def measure_arrays(idx: Indices, qpos, qvel, xp=jnp) -> Measurement:
    """Encoder and IMU readings from qpos / qvel (the module docstring's conventions)."""
    i = idx
    quat = qpos[..., i.qpos_quat: i.qpos_quat + 4]
    omega = tuple(qvel[..., i.qvel_ang + k] for k in range(3))  # root, body frame
    roll, base_pitch, _ = quat_to_rpy(quat, xp)
    base_pitchdot, _ = _pitch_yaw_rates(roll, base_pitch, omega, xp)
    if i.plant == "satyrr":
        (knee, hip), (kneedot, hipdot) = ((qpos[..., j] for j in i.qpos_legs),
                                          (qvel[..., j] for j in i.qvel_legs))
        quat, omega = _turn_about_y(quat, omega, knee + hip, kneedot + hipdot, xp)
        half = satyrr.BETA0 - 0.5 * knee
        height = 2.0 * P.L_SINE * xp.cos(half) - P.H_HIP
        heightdot = P.L_SINE * xp.sin(half) * kneedot
    else:
        height, heightdot = qpos[..., i.qpos_legs[0]], qvel[..., i.qvel_legs[0]]
    roll, pitch, yaw = quat_to_rpy(quat, xp)
    pitchdot, yawdot = _pitch_yaw_rates(roll, pitch, omega, xp)
    wheel = 0.5 * (qpos[..., i.qpos_wheel_l] + qpos[..., i.qpos_wheel_r])
    wheeldot = 0.5 * (qvel[..., i.qvel_wheel_l] + qvel[..., i.qvel_wheel_r])
    return Measurement(
        x=P.R_WHEEL * (wheel + base_pitch),
        theta=pitch,
        xdot=P.R_WHEEL * (wheeldot + base_pitchdot),
        thetadot=pitchdot,
        yaw=yaw,
        yawdot=yawdot,
        height=height,
        heightdot=heightdot,
    )


def leg_targets(height_offset, xp=jnp):
    """The ``satyrr`` plant's (knee, hip) servo targets (rad) for a hip ``height_offset``
    m above nominal (:mod:`hybrid_lmc_jax.robot.satyrr`: 2 delta and -delta)."""
    beta = xp.arccos(xp.clip((P.H_HIP + height_offset) / (2.0 * P.L_SINE), -1.0, 1.0))
    delta = satyrr.BETA0 - beta
    return 2.0 * delta, -delta


class Satyrr:
    """SATYRR compiled for MuJoCo (``mj_model``) and MJX (``mjx_model``)."""

    def __init__(self, opts: SimOptions = SimOptions()):
        self.opts = opts
        self.plant = opts.plant
        self.xml = satyrr.satyrr_mjcf(opts) if opts.plant == "satyrr" else wip_plant.wip_mjcf(opts)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        self.mjx_model = mjx.put_model(self.mj_model)
        self.idx = _indices(self.mj_model, opts.plant)
        m, i = self.mj_model, self.idx
        self._torso_inertia0 = np.array(m.body_inertia[i.body_torso])
        self._torso_ipos0 = np.array(m.body_ipos[i.body_torso])
        self._torso_ipos0[0] = 0.0  # torso_com_x is absolute (the MJCF's is the nominal)
        self._com_axis = ("xyz".index(opts.case_com_axis) if opts.case_com_axis != "ray"
                          else None)
        # "ray": the case's CoM moves along the ray from the axle through the torso's CoM
        # (its height above the axle: the torso frame's origin is the hip, h above it)
        self._torso_com_z = float(self._torso_ipos0[2] + P.H_HIP)
        self._pair_friction0 = np.array(m.pair_friction)
        self._gear0 = np.array(m.actuator_gear[:, 0])
        self._subtreemass0 = np.array(m.body_subtreemass)

    # ----------------------------------------------------------------- parameters
    def _param_fields(self, mass, gear, friction, com, torso_com_x) -> dict[str, jax.Array]:
        """The model fields that one parameter set changes (a pure function)."""
        mx, i = self.mjx_model, self.idx
        dm = mass - P.TORSO_MASS_NOMINAL
        body_mass = jnp.asarray(mx.body_mass).at[i.body_torso].set(mass)
        inertia = jnp.asarray(mx.body_inertia).at[i.body_torso].set(
            jnp.asarray(self._torso_inertia0) * (mass / P.TORSO_MASS_NOMINAL)
        )
        ipos = jnp.asarray(mx.body_ipos).at[i.body_torso].set(jnp.asarray(self._torso_ipos0))
        ipos = ipos.at[i.body_torso].add(self._com_shift(com, torso_com_x))
        # subtree masses of the torso and of every body above it (world included)
        sub = jnp.asarray(self._subtreemass0)
        sub = sub.at[jnp.array(i.torso_chain)].add(dm)
        gears = jnp.asarray(mx.actuator_gear)
        wheels = jnp.array([i.act_wheel_l, i.act_wheel_r])
        gears = gears.at[wheels, 0].set(jnp.asarray(self._gear0)[wheels] * gear)
        fric = jnp.asarray(self._pair_friction0)
        fric = fric.at[:, 0:2].set(fric[:, 0:2] * friction)
        return {
            "body_mass": body_mass,
            "body_inertia": inertia,
            "body_ipos": ipos,
            "body_subtreemass": sub,
            "actuator_gear": gears,
            "pair_friction": fric,
        }

    def _com_shift(self, com, torso_com_x):
        """The torso CoM's move (3,) in its frame: torso_com_x forward, then the case's
        ``com`` along ``case_com_axis`` (for "ray": ``com`` is the rise along the ray from
        the axle through the CoM, so the CoM keeps its angle about the axle)."""
        if self._com_axis is not None:
            return jnp.zeros(3).at[0].add(torso_com_x).at[self._com_axis].add(com)
        z = self._torso_com_z
        return jnp.stack([torso_com_x * (1.0 + com / z), jnp.zeros_like(com), com])

    def param_fields(self, params: P.PhysicalParams) -> dict[str, jax.Array]:
        """:meth:`_param_fields` of one validated parameter set (for MuJoCo-C models)."""
        return self._param_fields(*params.as_tuple())

    def apply_params(self, mass, gear, friction, com, torso_com_x, model=None):
        """The model with one physical parameter set written in (pure; jit/vmap-able)."""
        model = self.mjx_model if model is None else model
        return model.replace(**self._param_fields(mass, gear, friction, com, torso_com_x))

    def batch_model(self, batch: P.ParamBatch):
        """A batched ``mjx.Model`` for a batch of parameter sets, and its vmap in_axes.

        Only the fields that the parameters change carry the batch axis; the rest of the
        model is shared. ``jax.vmap(f, in_axes=(in_axes, 0))(model, data)`` then runs
        robot i with parameter set i.
        """
        fields = jax.vmap(self._param_fields)(*[jnp.asarray(a) for a in batch])
        model = self.mjx_model.replace(**fields)
        in_axes = jax.tree_util.tree_map(lambda _: None, self.mjx_model)
        in_axes = in_axes.replace(**{k: 0 for k in fields})
        return model, in_axes

    def params_of(self, model) -> P.ParamBatch:
        """Read the physical parameters back out of a (batched) model; the inverse of
        :meth:`apply_params`, used to check that instance i carries parameter set i."""
        i = self.idx
        mass = model.body_mass[..., i.body_torso]
        gear = model.actuator_gear[..., i.act_wheel_l, 0] / self._gear0[i.act_wheel_l]
        friction = model.pair_friction[..., 0, 0] / self._pair_friction0[0, 0]
        ipos = model.body_ipos[..., i.body_torso, :] - self._torso_ipos0
        if self._com_axis is None:  # "ray": inverse of _com_shift
            com = ipos[..., 2]
            x = ipos[..., 0] / (1.0 + com / self._torso_com_z)
        else:
            com = ipos[..., self._com_axis]
            x = ipos[..., 0] - (com if self._com_axis == 0 else 0.0)
        return P.ParamBatch(mass, gear, friction, com, x)

    # ----------------------------------------------------------------- state
    def init_qpos(self, pitch=0.0, x=0.0, yaw=0.0) -> jax.Array:
        """Standing configuration: axle at height r, leaning ``pitch`` about the axle,
        wheel encoders zeroed so that x_w starts at ``x``."""
        i = self.idx
        qpos = jnp.asarray(self.mj_model.qpos0, dtype=jnp.float32)
        cy, sy = jnp.cos(yaw), jnp.sin(yaw)
        qpos = qpos.at[0:3].set(jnp.stack([x * cy, x * sy, jnp.asarray(P.R_WHEEL, jnp.float32)]))
        half_p, half_y = pitch / 2.0, yaw / 2.0
        quat = jnp.stack(
            [
                jnp.cos(half_p) * jnp.cos(half_y),
                -jnp.sin(half_p) * jnp.sin(half_y),
                jnp.sin(half_p) * jnp.cos(half_y),
                jnp.cos(half_p) * jnp.sin(half_y),
            ]
        )
        qpos = qpos.at[i.qpos_quat : i.qpos_quat + 4].set(quat)
        wheel = x / P.R_WHEEL - pitch  # legs at their nominal joint angles (0)
        qpos = qpos.at[i.qpos_wheel_l].set(wheel).at[i.qpos_wheel_r].set(wheel)
        return qpos

    def rolling_qvel(self, xdot, yaw=0.0) -> jax.Array:
        """qvel of the upright robot rolling without slip at forward speed ``xdot`` (m/s)
        along heading ``yaw``: the base's world-frame velocity and both wheels at
        xdot / r (x_w = r (wheel + pitch), pitch rate zero); everything else at rest."""
        i = self.idx
        lin = i.qvel_ang - 3  # the free joint's linear velocity (world frame)
        qvel = jnp.zeros(self.mj_model.nv, jnp.float32)
        v = jnp.stack([xdot * jnp.cos(yaw), xdot * jnp.sin(yaw), jnp.zeros_like(xdot)])
        spin = xdot / P.R_WHEEL
        return qvel.at[lin:lin + 3].set(v).at[i.qvel_wheel_l].set(spin).at[
            i.qvel_wheel_r].set(spin)

    def init_data(self, model=None, pitch=0.0, x=0.0, yaw=0.0, qvel=None, forward=True):
        """MJX data at rest (or with ``qvel``) in the standing configuration.

        ``forward=False`` skips ``mjx.forward``: qpos/qvel are set (all that
        :meth:`measure` and the next :meth:`step` read; ``mjx.step`` recomputes the rest),
        the derived fields (positions, contacts) stay zero until the first step. Env resets
        use it: it halves the compile time of every program that resets.
        """
        model = self.mjx_model if model is None else model
        data = mjx.make_data(model)
        data = data.replace(qpos=self.init_qpos(pitch, x, yaw))
        if qvel is not None:
            data = data.replace(qvel=qvel)
        return mjx.forward(model, data) if forward else data

    def step(self, model, data, ctrl: jax.Array):
        """One physics step with actuator controls ``ctrl`` (:meth:`ctrl`)."""
        return mjx.step(model, data.replace(ctrl=ctrl))

    def forward(self, model, data):
        return mjx.forward(model, data)

    def measure(self, data) -> Measurement:
        """Encoder and IMU readings from MJX (or MuJoCo) data; see the module docstring."""
        return measure_arrays(self.idx, data.qpos, data.qvel)

    def height_state(self, data) -> tuple[jax.Array, jax.Array]:
        """The ``wip`` plant's torso slide displacement and rate (what its height servo
        reads each physics step)."""
        i = self.idx.qpos_legs[0], self.idx.qvel_legs[0]
        return data.qpos[..., i[0]], data.qvel[..., i[1]]

    def wheel_velocity(self, data) -> jax.Array:
        """Mean wheel joint speed (rad/s), what the wheel encoders report."""
        i = self.idx
        return 0.5 * (data.qvel[..., i.qvel_wheel_l] + data.qvel[..., i.qvel_wheel_r])

    def torso_top_z(self, data) -> jax.Array:
        """Height above the floor of the torso geom's top centre (for fall detection)."""
        i = self.idx
        xmat = data.geom_xmat[..., i.geom_torso, :, :]
        centre = data.geom_xpos[..., i.geom_torso, :]
        half = self.mj_model.geom_size[i.geom_torso, 2]
        return centre[..., 2] + half * xmat[..., 2, 2]

    def ctrl(self, tau_left, tau_right, legs) -> jax.Array:
        """Actuator controls: the wheel torques (N m) and the legs' commands ``legs``
        (the slide force in N on the ``wip`` plant, (knee, hip) targets in rad on
        ``satyrr``)."""
        i = self.idx
        c = jnp.zeros(self.mj_model.nu, dtype=jnp.float32)
        c = c.at[i.act_wheel_l].set(tau_left).at[i.act_wheel_r].set(tau_right)
        return c.at[jnp.array(i.act_legs)].set(jnp.reshape(jnp.asarray(legs, jnp.float32), -1))


_DEFAULT: dict[str, Satyrr] = {}


def default_robot(plant: str = "satyrr") -> Satyrr:
    """A shared :class:`Satyrr` with default options of ``plant`` (compiled once per
    process)."""
    if plant not in _DEFAULT:
        _DEFAULT[plant] = Satyrr(SimOptions(plant=plant))
    return _DEFAULT[plant]
