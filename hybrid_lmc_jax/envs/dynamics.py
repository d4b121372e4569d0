"""One control tick of SATYRR: wheel torques held over ``n_substeps`` physics steps, the
height PD servoing the torso slide at every physics step (as a joint servo would)."""

from __future__ import annotations

import jax

from hybrid_lmc_jax.control import Desired, Gains, height_pd
from hybrid_lmc_jax.robot import Satyrr


def control_step(robot: Satyrr, model, data, wheel_left, wheel_right, des: Desired,
                 gains: Gains, n_substeps: int):
    """Advance ``data`` by one control period (``n_substeps`` physics steps)."""

    def substep(d, _):
        h, hdot = robot.height_state(d)
        f = height_pd(h, hdot, des.height, gains.kp_height, gains.kd_height)
        return robot.step(model, d, robot.ctrl(wheel_left, wheel_right, f)), None

    data, _ = jax.lax.scan(substep, data, None, length=n_substeps)
    return data
