"""The ``wip`` plant: SATYRR as its own reduced-order model, eq. (1) exactly.

The model this project started from, kept selectable (``--plant wip``) so that a user can
see what the multi-body robot's mismatch with eq. (1) does (the default plant is
:mod:`hybrid_lmc_jax.robot.satyrr`). Built from Table I of the paper.

Every number comes from Table I (see :mod:`hybrid_lmc_jax.robot.params`) or is derived
from it here, with the derivation beside it. What the paper does not give (motor torque
limits, the split of m0 and I0 between legs and torso, solver settings) is chosen and
named as a choice.

Bodies (all collisions off except two explicit wheel-floor contact pairs, so MJX checks
exactly two sphere-plane contacts per step):

* ``legs``   the free-floating root: the lower body from the wheel axle to the hip, a
             slender rod of length h = 0.26 m. Mass m0 - 4.05 = 2.75 kg.
* ``torso``  the upper body, on a slide joint ``height`` along the legs' axis at the hip;
             the height PD holds it. Mass 4.05 kg (case 1), scaled by ``mass``.
* ``wheel_left`` / ``wheel_right`` on hinge joints about the axle, at +-w/2. Eq. (1) lumps
             both wheels (m_w, I_w), so each wheel carries half of m_w and of I_w.

The legs + torso together weigh m0 = 6.8 kg with their CoM at L = 0.28 m above the axle
and a pitch inertia I0 = 0.16 kg m^2 about that CoM, as in Table I:

* legs CoM at h/2 = 0.13 m (uniform rod), so the torso's CoM sits at
  z_t = (m0 L - m_legs h/2) / m_torso = 0.3819 m above the axle (0.1219 m above the hip);
* the parallel-axis terms give m_legs (0.13 - L)^2 + m_torso (z_t - L)^2 = 0.1039 kg m^2;
  the legs' own rod inertia is m_legs h^2 / 12 = 0.0155 kg m^2, so the torso's own pitch
  inertia is what is left of I0: 0.0406 kg m^2.

Actuators: torque motors on the wheels, ``ctrl`` in N m of wheel torque, ``gear`` = 1 for
the nominal robot (the case's gear scale multiplies it); a force motor on the height
slide. The wheel torque limit (8 N m a wheel) is a choice: the paper gives none, and the
LQR needs about 1 N m in total to hold a 0.05 rad lean.
"""

from __future__ import annotations

from hybrid_lmc_jax.robot import params as P
from hybrid_lmc_jax.robot.options import SimOptions, option_xml

# --- derived mass properties (see the module docstring) -----------------------------
LEGS_COM_Z = P.H_HIP / 2.0
TORSO_COM_Z = (P.M0 * P.L - P.LEGS_MASS * LEGS_COM_Z) / P.TORSO_MASS_NOMINAL
TORSO_COM_ABOVE_HIP = TORSO_COM_Z - P.H_HIP
_PARALLEL = P.LEGS_MASS * (LEGS_COM_Z - P.L) ** 2 + P.TORSO_MASS_NOMINAL * (TORSO_COM_Z - P.L) ** 2
LEGS_PITCH_INERTIA = P.LEGS_MASS * P.H_HIP**2 / 12.0
TORSO_PITCH_INERTIA = P.I0 - _PARALLEL - LEGS_PITCH_INERTIA
# Roll like pitch (the bodies are roughly as deep as they are wide); yaw of a slender
# upright body is small: half of pitch for the torso, a tenth for the rod-like legs.
TORSO_INERTIA = (TORSO_PITCH_INERTIA, TORSO_PITCH_INERTIA, 0.5 * TORSO_PITCH_INERTIA)
LEGS_INERTIA = (LEGS_PITCH_INERTIA, LEGS_PITCH_INERTIA, 0.1 * LEGS_PITCH_INERTIA)
WHEEL_MASS = P.M_W / 2.0
WHEEL_SPIN_INERTIA = P.I_W / 2.0
WHEEL_PERP_INERTIA = WHEEL_SPIN_INERTIA / 2.0  # thin disk: I_perp = I_spin / 2

assert TORSO_PITCH_INERTIA > 0.0, "Table I's I0 is too small for this mass split"


def _vec(*xs: float) -> str:
    return " ".join(f"{x:.9g}" for x in xs)


def wip_mjcf(opts: SimOptions = SimOptions()) -> str:
    """The MJCF text of the nominal WIP-plant SATYRR (case 1)."""
    r, w, h = P.R_WHEEL, P.W_TRACK, P.H_HIP
    wheel_inertia = _vec(WHEEL_PERP_INERTIA, WHEEL_SPIN_INERTIA, WHEEL_PERP_INERTIA)
    mu = opts.friction
    tl, fl = opts.wheel_torque_limit, opts.height_force_limit

    def wheel(side: str, y: float) -> str:
        return f"""
      <body name="wheel_{side}" pos="0 {y:.9g} 0">
        <joint name="wheel_{side}" type="hinge" axis="0 1 0" damping="{opts.wheel_damping:g}"/>
        <inertial pos="0 0 0" mass="{WHEEL_MASS:.9g}" diaginertia="{wheel_inertia}"/>
        <geom name="wheel_{side}" type="sphere" size="{r:.9g}" rgba="0.15 0.15 0.15 1"/>
      </body>"""

    return f"""<mujoco model="satyrr_wip">
  <compiler angle="radian" autolimits="true"/>
  {option_xml(opts)}
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.8 0.8 0.8 1"/>
    <body name="legs" pos="0 0 {r:.9g}">
      <freejoint name="root"/>
      <inertial pos="0 0 {LEGS_COM_Z:.9g}" mass="{P.LEGS_MASS:.9g}"
                diaginertia="{_vec(*LEGS_INERTIA)}"/>
      <geom name="legs" type="capsule" fromto="0 0 0 0 0 {h:.9g}" size="0.025"
            rgba="0.3 0.4 0.7 1"/>{wheel("left", w / 2)}{wheel("right", -w / 2)}
      <body name="torso" pos="0 0 {h:.9g}">
        <joint name="height" type="slide" axis="0 0 1"/>
        <inertial pos="0 0 {TORSO_COM_ABOVE_HIP:.9g}" mass="{P.TORSO_MASS_NOMINAL:.9g}"
                  diaginertia="{_vec(*TORSO_INERTIA)}"/>
        <geom name="torso" type="box" size="0.06 0.1 0.14" pos="0 0 0.14"
              rgba="0.7 0.4 0.3 1"/>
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
    <motor name="height" joint="height" gear="1" ctrlrange="{-fl:g} {fl:g}"/>
  </actuator>
</mujoco>
"""


