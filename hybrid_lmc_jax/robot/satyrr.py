"""The MJCF of SATYRR as a multi-body robot (the ``satyrr`` plant, the default).

The paper's LQR is designed on eq. (1), a wheeled inverted pendulum (WIP) with Table I's
numbers; the robot it runs on is not that pendulum. This model is the robot: two-link
legs with a knee, a hip, and a torso whose centre of mass is off the axle-hip line, with
masses and inertias that sum to Table I for the nominal robot. The mismatch between it
and eq. (1) is physical: the LQR reads the torso's IMU pitch, and the robot balances with
its whole-body CoM over the axle, i.e. leaning by the angle of that CoM off the
axle-hip line.

Geometry (sagittal plane; frames x forward, z up along the axle-hip line at rest):

* ``shin`` (the free-floating root, origin on the wheel axle): both legs' lower links,
  lumped (one body, two capsules at +-y for the picture), from the axle to the knee.
  Each link is L_sine = 0.15 m long (Table I), and the hip sits at h = 0.26 m above the
  axle (Table I), so the links make beta0 = acos(h / (2 L_sine)) = 29.9 degrees with the
  axle-hip line and the knee sits 0.0748 m forward of it (knees forward, as a human's:
  a choice; the paper shows the robot but does not say).
* ``thigh`` on the hinge ``knee``: the upper links, lumped, knee to hip.
* ``torso`` on the hinge ``hip``: the upper body, CoM at ``TORSO_COM_Z`` above the axle
  and ``torso_com_x`` forward of the axle-hip line (a physical parameter, see
  :mod:`hybrid_lmc_jax.robot.params`).
* ``wheel_left`` / ``wheel_right`` on hinges about the axle at +-w/2 (each half of
  Table I's m_w and I_w, as eq. (1) lumps both).

Height servo: MuJoCo position actuators on the knee and the hip (torque =
kp (target - q) - kv qdot, a joint servo as on the hardware). For a hip height h + dh the
links make beta = acos((h + dh) / (2 L_sine)) with the axle-hip line; with
delta = beta0 - beta the knee's target is 2 delta and the hip's -delta, which keeps the
torso aligned with the axle-hip line
(:func:`hybrid_lmc_jax.robot.model.leg_targets`). At rest (dh = 0) both are 0.

Mass properties (:func:`mass_properties`), for the nominal robot (torso 4.05 kg, the
plant's identified torso offset): each lumped link weighs half the legs' 2.75 kg, a
uniform rod with its CoM at its middle, so the legs' CoM sits 0.0374 m forward of the
axle-hip line at h / 2. The torso's height is set so that the whole body's CoM is at
distance L = 0.28 m from the axle (Table I), and its own pitch inertia so that the
body's pitch inertia about that CoM is I0 = 0.16 kg m^2 (Table I). The horizontal CoM
offset of the whole body is then (m_legs 0.0374 + m_torso torso_com_x) / m0: the robot
balances leaning back by about that over L, and the LQR of eq. (1), which assumes an
offset of 0, holds it there at x = (K_theta / K_x) theta from its target.
"""

from __future__ import annotations

import dataclasses
import math

from hybrid_lmc_jax.robot import params as P
from hybrid_lmc_jax.robot.options import SimOptions, option_xml

BETA0 = math.acos(P.H_HIP / (2.0 * P.L_SINE))  # rad, each link's angle to the axle-hip line
KNEE_X = P.L_SINE * math.sin(BETA0)  # m, knee forward of the axle-hip line
KNEE_Z = P.L_SINE * math.cos(BETA0)  # m, = h / 2
LEG_Y = 0.08  # m, the legs' lateral position (picture and roll/yaw inertia only)
WHEEL_MASS = P.M_W / 2.0
WHEEL_SPIN_INERTIA = P.I_W / 2.0
WHEEL_PERP_INERTIA = WHEEL_SPIN_INERTIA / 2.0  # thin disk: I_perp = I_spin / 2


@dataclasses.dataclass(frozen=True)
class Part:
    """A lumped mass in the shin frame at rest (origin on the axle, z to the hip)."""

    mass: float
    x: float
    z: float
    pitch_inertia: float = 0.0  # about its own CoM


@dataclasses.dataclass(frozen=True)
class MassProperties:
    """Where the nominal robot's mass sits (shin frame at rest)."""

    torso_com_x: float  # m, the offset these properties were built for
    shin: Part
    thigh: Part  # the upper links and the actuators at the hip
    torso: Part
    com_x: float  # m, whole body (above the wheels) CoM forward of the axle-hip line
    com_z: float  # m above the axle
    pitch_inertia: float  # kg m^2 about the whole body's CoM (= I0)

    @property
    def lean(self) -> float:
        """rad, the IMU pitch at which this body balances (its CoM over the axle)."""
        return -math.atan2(self.com_x, self.com_z)


def _combine(parts: list[Part]) -> Part:
    m = sum(p.mass for p in parts)
    x = sum(p.mass * p.x for p in parts) / m
    z = sum(p.mass * p.z for p in parts) / m
    i = sum(p.pitch_inertia + p.mass * ((p.x - x) ** 2 + (p.z - z) ** 2) for p in parts)
    return Part(m, x, z, i)


def leg_parts(actuator_mass: float) -> tuple[Part, Part]:
    """(shin, thigh) of the lumped legs: the links share what the actuators at the hip
    leave of the legs' 2.75 kg, each a uniform rod with its CoM at its middle."""
    link = (P.LEGS_MASS - actuator_mass) / 2.0
    rod = link * P.L_SINE**2 / 12.0
    shin = Part(link, KNEE_X / 2.0, KNEE_Z / 2.0, rod)
    thigh = _combine([Part(link, KNEE_X / 2.0, 3.0 * KNEE_Z / 2.0, rod),
                      Part(actuator_mass, 0.0, P.H_HIP)])
    return shin, thigh


def mass_properties(torso_com_x: float, actuator_mass: float) -> MassProperties:
    """The torso's height and pitch inertia that make the nominal body Table I's
    (m0, L, I0), for a torso CoM offset and the actuators' mass at the hip."""
    if not 0.0 <= actuator_mass < P.LEGS_MASS:
        raise ValueError(f"leg_actuator_mass must be in [0, {P.LEGS_MASS:g}) kg")
    shin, thigh = leg_parts(actuator_mass)
    mt = P.TORSO_MASS_NOMINAL
    com_x = (shin.mass * shin.x + thigh.mass * thigh.x + mt * torso_com_x) / P.M0
    com_z = math.sqrt(P.L**2 - com_x**2)  # |CoM - axle| = L
    torso_z = (P.M0 * com_z - shin.mass * shin.z - thigh.mass * thigh.z) / mt
    about_com = sum(p.pitch_inertia + p.mass * ((p.x - com_x) ** 2 + (p.z - com_z) ** 2)
                    for p in (shin, thigh, Part(mt, torso_com_x, torso_z)))
    torso_inertia = P.I0 - about_com
    if torso_inertia <= 0.0:
        raise ValueError("Table I's I0 is too small for this mass split")
    return MassProperties(torso_com_x, shin, thigh, Part(mt, torso_com_x, torso_z, torso_inertia),
                          com_x, com_z, P.I0)


def nominal_properties(opts: SimOptions = SimOptions()) -> MassProperties:
    return mass_properties(P.PLANT_TORSO_COM_X["satyrr"], opts.leg_actuator_mass)


NOMINAL = nominal_properties()
TORSO_COM_Z = NOMINAL.torso.z


def _body_inertia(part: Part, depth_sq: float, width_sq: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) principal inertia: pitch as derived, roll and yaw from the
    part's mass spread over ``depth_sq`` / ``width_sq`` (a choice: only pitch is in
    Table I)."""
    return (part.mass * (LEG_Y**2 + depth_sq), part.pitch_inertia,
            part.mass * (LEG_Y**2 + width_sq))


def _vec(*xs: float) -> str:
    return " ".join(f"{x:.9g}" for x in xs)


def _capsules(name: str, x0: float, z0: float, x1: float, z1: float, rgba: str) -> str:
    return "".join(
        f"""
          <geom name="{name}_{side}" type="capsule" size="0.018" rgba="{rgba}"
                fromto="{_vec(x0, y, z0, x1, y, z1)}"/>"""
        for side, y in (("left", LEG_Y), ("right", -LEG_Y)))


def satyrr_mjcf(opts: SimOptions = SimOptions()) -> str:
    """The MJCF text of the nominal multi-body SATYRR (case 1)."""
    r, w, h = P.R_WHEEL, P.W_TRACK, P.H_HIP
    wheel_inertia = _vec(WHEEL_PERP_INERTIA, WHEEL_SPIN_INERTIA, WHEEL_PERP_INERTIA)
    mu = opts.friction
    tl, kp, kv, ll = opts.wheel_torque_limit, opts.leg_kp, opts.leg_kv, opts.leg_torque_limit
    props = nominal_properties(opts)
    shin, thigh, torso = props.shin, props.thigh, props.torso
    shin_i = _vec(*_body_inertia(shin, KNEE_Z**2 / 12.0, KNEE_X**2 / 12.0))
    thigh_i = _vec(*_body_inertia(thigh, KNEE_Z**2 / 12.0, KNEE_X**2 / 12.0))
    # the torso: roll like pitch (about as deep as it is wide), yaw half of pitch
    torso_i = _vec(torso.pitch_inertia, torso.pitch_inertia, 0.5 * torso.pitch_inertia)

    def wheel(side: str, y: float) -> str:
        return f"""
      <body name="wheel_{side}" pos="0 {y:.9g} 0">
        <joint name="wheel_{side}" type="hinge" axis="0 1 0" damping="{opts.wheel_damping:g}"/>
        <inertial pos="0 0 0" mass="{WHEEL_MASS:.9g}" diaginertia="{wheel_inertia}"/>
        <geom name="wheel_{side}" type="sphere" size="{r:.9g}" rgba="0.15 0.15 0.15 1"/>
      </body>"""

    def servo(joint: str) -> str:
        return (f'<position name="{joint}" joint="{joint}" kp="{kp:g}" kv="{kv:g}" '
                f'ctrlrange="-1.2 1.2" forcerange="{-ll:g} {ll:g}"/>')

    return f"""<mujoco model="satyrr">
  <compiler angle="radian" autolimits="true"/>
  {option_xml(opts)}
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.8 0.8 0.8 1"/>
    <body name="shin" pos="0 0 {r:.9g}">
      <freejoint name="root"/>
      <inertial pos="{_vec(shin.x, 0, shin.z)}" mass="{shin.mass:.9g}"
                diaginertia="{shin_i}"/>{_capsules("shin", 0, 0, KNEE_X, KNEE_Z, "0.3 0.4 0.7 1")}{wheel("left", w / 2)}{wheel("right", -w / 2)}
      <body name="thigh" pos="{_vec(KNEE_X, 0, KNEE_Z)}">
        <joint name="knee" type="hinge" axis="0 1 0"/>
        <inertial pos="{_vec(thigh.x - KNEE_X, 0, thigh.z - KNEE_Z)}" mass="{thigh.mass:.9g}"
                  diaginertia="{thigh_i}"/>{_capsules("thigh", 0, 0, -KNEE_X, KNEE_Z, "0.3 0.4 0.7 1")}
        <body name="torso" pos="{_vec(-KNEE_X, 0, h - KNEE_Z)}">
          <joint name="hip" type="hinge" axis="0 1 0"/>
          <inertial pos="{_vec(torso.x, 0, torso.z - h)}"
                    mass="{torso.mass:.9g}" diaginertia="{torso_i}"/>
          <geom name="torso" type="box" size="0.06 0.1 0.14" pos="0 0 0.14"
                rgba="0.7 0.4 0.3 1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair geom1="wheel_left" geom2="floor" condim="3" friction="{_vec(mu, mu, 0.005, 0.0001, 0.0001)}"/>
    <pair geom1="wheel_right" geom2="floor" condim="3" friction="{_vec(mu, mu, 0.005, 0.0001, 0.0001)}"/>
  </contact>
  <actuator>
    <motor name="wheel_left" joint="wheel_left" gear="1" ctrlrange="{-tl:g} {tl:g}"/>
    <motor name="wheel_right" joint="wheel_right" gear="1" ctrlrange="{-tl:g} {tl:g}"/>
    {servo("knee")}
    {servo("hip")}
  </actuator>
</mujoco>
"""
