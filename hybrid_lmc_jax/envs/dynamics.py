"""One control tick of SATYRR: wheel torques held over ``n_substeps`` physics steps while
the height servo holds the body's height.

The height servo is the plant's: on ``satyrr`` the knee and hip position servos (MuJoCo
actuators, their targets set once a tick from the desired height,
:func:`hybrid_lmc_jax.robot.model.leg_targets`); on ``wip`` the PD force on the torso's
slide, recomputed at every physics step as a joint servo would (``height_pd``)."""

from __future__ import annotations

import jax

from hybrid_lmc_jax.control import Desired, Gains, height_pd
from hybrid_lmc_jax.robot import Satyrr
from hybrid_lmc_jax.robot.model import leg_targets


def control_step(robot: Satyrr, model, data, wheel_left, wheel_right, des: Desired,
                 gains: Gains, n_substeps: int):
    """Advance ``data`` by one control period (``n_substeps`` physics steps)."""
    if robot.plant == "satyrr":
        ctrl = robot.ctrl(wheel_left, wheel_right, leg_targets(des.height))

        def substep(d, _):
            return robot.step(model, d, ctrl), None
    else:
        def substep(d, _):
            h, hdot = robot.height_state(d)
            f = height_pd(h, hdot, des.height, gains.kp_height, gains.kd_height)
            return robot.step(model, d, robot.ctrl(wheel_left, wheel_right, f)), None

    data, _ = jax.lax.scan(substep, data, None, length=n_substeps)
    return data
