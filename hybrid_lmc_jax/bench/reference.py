"""The bare two-wheel reference model of docs/design.md: section 1's yardstick for what
the SATYRR env's own work costs (:class:`TwoWheelReference`)."""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
from mujoco import mjx

from hybrid_lmc_jax.control.lqr import PAPER_K
from hybrid_lmc_jax.robot import SimOptions
from hybrid_lmc_jax.robot import params as P
from hybrid_lmc_jax.robot.model import quat_to_rpy
from hybrid_lmc_jax.robot.options import option_xml


class TwoWheelReference:
    """The bare two-wheel reference of docs/design.md: a free body (m0 of Table I at L above
    the axle, pitch inertia I0) on two hinged sphere wheels (radius r = 0.06 m, track
    w = 0.22 m, each half of m_w and I_w), total mass 7.23 kg; explicit wheel-floor contact
    pairs only; torque motors on the wheels; the timestep, integrator, solver iterations,
    torque limit and friction of :class:`~hybrid_lmc_jax.robot.SimOptions`. One step is
    ``mjx.step`` with the wheel torque u r, u = -K q of the paper's gain on its measured
    q = [x_w, theta, xdot_w, thetadot], split equally between the wheels."""

    def __init__(self, opts=None):
        o = SimOptions() if opts is None else opts
        self.opts = o
        self.xml = self.mjcf(o)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        self.model = mjx.put_model(self.mj_model)
        self.K = jnp.asarray(PAPER_K, jnp.float32)
        self.r = float(P.R_WHEEL)
        self.total_mass = float(self.mj_model.body_mass.sum())

    @staticmethod
    def mjcf(o) -> str:
        r, w = P.R_WHEEL, P.W_TRACK
        mw, iw = P.M_W / 2.0, P.I_W / 2.0
        mu, tl = o.friction, o.wheel_torque_limit

        def wheel(side, y):
            return (f'<body name="wheel_{side}" pos="0 {y:.9g} 0">'
                    f'<joint name="wheel_{side}" type="hinge" axis="0 1 0"/>'
                    f'<inertial pos="0 0 0" mass="{mw:.9g}" '
                    f'diaginertia="{iw / 2:.9g} {iw:.9g} {iw / 2:.9g}"/>'
                    f'<geom name="wheel_{side}" type="sphere" size="{r:.9g}"/></body>')

        pair = f'condim="3" friction="{mu:g} {mu:g} 0.005 0.0001 0.0001"'
        return f"""<mujoco model="two_wheel_reference">
  <compiler angle="radian" autolimits="true"/>
  {option_xml(o)}
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05"/>
    <body name="body" pos="0 0 {r:.9g}">
      <freejoint name="root"/>
      <inertial pos="0 0 {P.L:.9g}" mass="{P.M0:.9g}"
                diaginertia="{P.I0:.9g} {P.I0:.9g} {P.I0 / 4:.9g}"/>
      {wheel("left", w / 2)}
      {wheel("right", -w / 2)}
    </body>
  </worldbody>
  <contact>
    <pair geom1="wheel_left" geom2="floor" {pair}/>
    <pair geom1="wheel_right" geom2="floor" {pair}/>
  </contact>
  <actuator>
    <motor name="wheel_left" joint="wheel_left" gear="1" ctrlrange="{-tl:g} {tl:g}"/>
    <motor name="wheel_right" joint="wheel_right" gear="1" ctrlrange="{-tl:g} {tl:g}"/>
  </actuator>
</mujoco>
"""

    def init(self, pitch):
        """Standing on both wheels, leaning ``pitch`` (rad) about the axle, at rest."""
        d = mjx.make_data(self.model)
        quat = jnp.stack([jnp.cos(pitch / 2), 0.0 * pitch, jnp.sin(pitch / 2), 0.0 * pitch])
        q = d.qpos.at[2].set(self.r).at[3:7].set(quat).at[7].set(-pitch).at[8].set(-pitch)
        return d.replace(qpos=q)

    def pitch(self, d):
        return quat_to_rpy(d.qpos[..., 3:7])[1]

    def step(self, d):
        roll, pitch, _ = quat_to_rpy(d.qpos[3:7])
        pitchdot = d.qvel[4] * jnp.cos(roll) - d.qvel[5] * jnp.sin(roll)
        x = self.r * (0.5 * (d.qpos[7] + d.qpos[8]) + pitch)
        xdot = self.r * (0.5 * (d.qvel[6] + d.qvel[7]) + pitchdot)
        tau = self.r * -jnp.sum(self.K * jnp.stack([x, pitch, xdot, pitchdot]))
        return mjx.step(self.model, d.replace(ctrl=jnp.stack([0.5 * tau, 0.5 * tau])))
