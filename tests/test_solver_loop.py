"""robot/solver_loop.py: HLMC_SOLVER_LOOP=bounded makes MJX's solver loop a scan of
opt.iterations trips: the vmapped step's jaxpr has no while loop left (MJX's, the
default, has one), a rollout of 8 robots under random torques is bitwise MJX's, and
``unrolled`` equal to float32 rounding; the trip bound is the model's opt.iterations and
is cleared after each solve; a bad HLMC_SOLVER_LOOP is refused in one line."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax import xla_options
from hybrid_lmc_jax.robot import solver_loop
from hybrid_lmc_jax.robot.model import default_robot

N, STEPS = 8, 40


@pytest.fixture(scope="module")
def robot():
    return default_robot()


@pytest.fixture(scope="module")
def start(robot):
    pitch = jnp.linspace(-0.25, 0.25, N)
    return jax.jit(jax.vmap(lambda p: robot.init_data(robot.mjx_model, pitch=p, forward=False)))(
        pitch)


def _rollout(robot, d, ctrl):
    m = robot.mjx_model

    def tick(d, c):
        d = jax.vmap(lambda dd, cc: robot.step(m, dd, cc))(d, c)
        return d, (d.qpos, d.qvel, d.qacc)

    return jax.lax.scan(tick, d, ctrl)[1]


def _primitives(jaxpr) -> set[str]:
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for sub in jax.core.jaxprs_in_params(eqn.params):
            names |= _primitives(sub)
    return names


def _traced(robot, mode, monkeypatch, fn=jax.make_jaxpr, *args):
    """``fn`` of a function object traced for the first time (jax caches a function's
    trace whatever the setting) under HLMC_SOLVER_LOOP=mode."""
    monkeypatch.setenv(xla_options.SOLVER_LOOP_ENV, mode)
    try:
        return fn(functools.partial(_rollout, robot))(*args)
    finally:
        monkeypatch.delenv(xla_options.SOLVER_LOOP_ENV)


def test_the_bounded_step_has_no_while_loop_left(robot, start, monkeypatch):
    assert solver_loop.installed()
    ctrl = jnp.zeros((1, N, robot.mjx_model.nu))
    bounded = _traced(robot, "bounded", monkeypatch, jax.make_jaxpr, start, ctrl)
    mjx_own = jax.make_jaxpr(functools.partial(_rollout, robot))(start, ctrl)  # default
    assert "while" in _primitives(mjx_own.jaxpr)
    assert "while" not in _primitives(bounded.jaxpr)
    assert getattr(solver_loop._bound, "iterations", None) is None  # cleared after solve


def test_rollouts_equal_mjx_while_loop(robot, start, monkeypatch):
    ctrl = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (STEPS, N, robot.mjx_model.nu))
    want = jax.jit(functools.partial(_rollout, robot))(start, ctrl)
    bounded = _traced(robot, "bounded", monkeypatch, jax.jit, start, ctrl)
    for g, w in zip(bounded, want, strict=True):
        assert np.all(np.isfinite(np.asarray(g)))
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))  # bitwise on the CPU
    assert float(jnp.max(jnp.abs(want[0][-1] - start.qpos))) > 1e-3  # the robots moved
    unrolled = _traced(robot, "unrolled", monkeypatch, jax.jit, start,
                       ctrl[:3])
    for g, w in zip(unrolled[:2], want[:2], strict=True):  # qpos, qvel over 3 steps
        np.testing.assert_allclose(np.asarray(g), np.asarray(w)[:3], rtol=1e-4, atol=1e-4)


def test_the_bound_is_opt_iterations():
    def cond(c):
        return c < 100  # a loop that would run 100 trips

    def body(c):
        return c + 1

    solver_loop._bound.iterations = 3
    try:
        out = solver_loop.bounded_while_loop(cond, body, jnp.int32(0))
    finally:
        solver_loop._bound.iterations = None
    assert int(out) == 3  # scan of 3 trips: the bound, not the loop's own 100
    assert int(solver_loop.bounded_while_loop(lambda c: c < 5, lambda c: c + 1,
                                              jnp.int32(0))) == 5  # no bound: a while


def test_a_bad_setting_is_one_line(monkeypatch):
    monkeypatch.setenv(xla_options.SOLVER_LOOP_ENV, "sometimes")
    with pytest.raises(ValueError, match="HLMC_SOLVER_LOOP must be one of while, bounded, unrolled"):
        xla_options.checked()
    monkeypatch.setenv(xla_options.SOLVER_LOOP_ENV, "bounded")
    assert xla_options.solver_loop_mode() == "bounded"
    assert "HLMC_SOLVER_LOOP=bounded" in xla_options.describe()
    monkeypatch.delenv(xla_options.SOLVER_LOOP_ENV)
    assert xla_options.solver_loop_mode() == "while"
    assert "HLMC_SOLVER_LOOP" not in xla_options.describe()
