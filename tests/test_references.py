"""Desired trajectories of the tasks (hybrid_lmc_jax/envs/references.py).

Every evaluation goes through a few jitted helpers with shared shapes (256 draws, a
1000-tick or a 1 ms grid) and results are checked in numpy, so the file compiles a
handful of small programs instead of one per eager op.
"""

from __future__ import annotations

import dataclasses
import functools
import secrets

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.envs import references as R

EPISODE = 10.0
N = 256  # draws per batch, for every check (one shape: one compilation per task)
TICKS = np.arange(1000) * 0.01  # 10 s at 100 Hz
FINE = np.arange(10001) * 1e-3  # 1 ms grid over the episode


@pytest.fixture
def key():
    """A fresh key per test; the seed is printed so a failure can be replayed."""
    seed = secrets.randbits(31)
    print(f"seed={seed}")
    return jax.random.key(seed)


def _np(tree):
    return jax.tree.map(np.asarray, tree)


@functools.partial(jax.jit, static_argnums=(0, 2))
def _sample_jit(task, key, n):
    return R.sample_batch(task, key, n)


def _sample(task, key, n=N):
    return _np(_sample_jit(task, key, n))


@functools.partial(jax.jit, static_argnums=0)
def _grid_jit(task, params, t):
    return jax.vmap(task, in_axes=(0, None))(params, t)


def _eval_grid(task, params, t):
    """A batch of draws (leading axis) on one shared time grid -> (draws, times)."""
    return _np(_grid_jit(task, params, np.asarray(t, np.float32)))


@functools.partial(jax.jit, static_argnums=0)
def _each_jit(task, params, t):
    return jax.vmap(task)(params, t)


def _eval_each(task, params, t):
    """Draw i at its own times t[i] (any trailing shape)."""
    return _np(_each_jit(task, params, np.asarray(t, np.float32)))


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _d_dt_jit(task, field, order, params, t):
    f = lambda p, s: getattr(task(p, s), field)  # noqa: E731
    for _ in range(order):
        f = jax.grad(f, argnums=1)
    return jax.vmap(jax.vmap(f, in_axes=(None, 0)))(params, t)


def _d_dt(task, field, order, params, t):
    """Autodiff d^order/dt^order of one Reference field; draw i at its times t[i, :]."""
    return np.asarray(_d_dt_jit(task, field, order, params, np.asarray(t, np.float32)))


def _tile(params, n=N):
    """One draw repeated n times (reuses the n-draw compilations)."""
    return jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (n,) + np.shape(a)), params)


def _good_csv(tmp_path, yaw=True):
    """A small recording, columns deliberately not in the documented order."""
    rows = np.array([[0.0, 0.0, 0.0, 0.0], [0.5, 0.1, 0.4, 0.2], [1.25, 0.4, 0.4, 0.5],
                     [2.0, 0.7, 0.0, 0.2]])
    cols = ["xdot_des", "t", "x_des"] + (["yaw_des"] if yaw else [])
    data = {"t": rows[:, 0], "x_des": rows[:, 1], "xdot_des": rows[:, 2], "yaw_des": rows[:, 3]}
    path = tmp_path / ("yaw.csv" if yaw else "noyaw.csv")
    lines = [",".join(cols)] + [",".join(f"{data[c][i]:g}" for c in cols) for i in range(4)]
    path.write_text("\n".join(lines) + "\n")
    return path, data


# ------------------------------------------------------------------ 1. jit + vmap


def test_every_task_jits_and_vmaps(tmp_path, key):
    """Every task (and a file task): jitted, vmapped sample for 256 envs, evaluated at
    1000 ticks and at one batched time per env (jax.jit(jax.vmap(task.__call__))):
    shapes, float32, finite, and the two evaluations agree."""
    tasks = [R.make_task(n) for n in R.TASK_NAMES]
    tasks.append(R.make_task(R.FILE_PREFIX + str(_good_csv(tmp_path)[0])))
    for task in tasks:
        params = _sample_jit(task, key, N)
        assert all(leaf.shape[0] == N for leaf in jax.tree.leaves(params)), task.name
        ref = _grid_jit(task, params, jnp.asarray(TICKS, jnp.float32))
        per_env = jax.jit(jax.vmap(task.__call__))(params, jnp.asarray(TICKS[:N], jnp.float32))
        for a, b in zip(ref, per_env, strict=True):
            assert a.shape == (N, 1000) and b.shape == (N,), task.name
            assert a.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(a))), task.name
        np.testing.assert_allclose(per_env.x, np.diagonal(np.asarray(ref.x)[:, :N]), atol=1e-6)
        one = jax.eval_shape(task, task.nominal(), jnp.float32(3.0))  # unbatched: scalars
        assert all(v.shape == () and v.dtype == jnp.float32 for v in one), task.name


def test_balance_is_all_zeros(key):
    task = R.make_task("balance")
    ref = _eval_grid(task, _sample(task, key), TICKS)
    assert all(np.abs(a).max() == 0.0 for a in ref) and not task.commands_yaw


# ------------------------------------------------------------------ 2. quintic, rest to rest


def test_quintic_values_and_derivatives():
    """Hand-worked: s(1/4) = 10/64 - 15/256 + 6/1024 = 0.103515625, ds(1/4) = 30/16 *
    9/16 = 1.0546875, d2s(1/4) = 60/4 * 3/4 * 1/2 = 5.625; s(1/2) = 1/2, ds(1/2) = 1.875,
    d2s(1/2) = 0; clamped outside; derivatives match autodiff; quintic_integral' = s."""
    s, ds, d2s = _np(jax.jit(R.quintic)(jnp.array([-1.0, 0.0, 0.25, 0.5, 1.0, 2.0])))
    np.testing.assert_allclose(s, [0, 0, 0.103515625, 0.5, 1, 1], atol=1e-7)
    np.testing.assert_allclose(ds, [0, 0, 1.0546875, 1.875, 0, 0], atol=1e-6)
    np.testing.assert_allclose(d2s, [0, 0, 5.625, 0, 0, 0], atol=1e-5)

    @jax.jit
    def autodiff(tau):
        g = jax.vmap(jax.grad(lambda u: R.quintic(u)[0]))(tau)
        g2 = jax.vmap(jax.grad(lambda u: R.quintic(u)[1]))(tau)
        return g, g2, jax.vmap(jax.grad(R.quintic_integral))(tau), R.quintic(tau)

    tau = np.linspace(0.01, 0.99, 37, dtype=np.float32)
    g, g2, _, (_, ds, d2s) = _np(autodiff(tau))
    np.testing.assert_allclose(g, ds, atol=1e-5)
    np.testing.assert_allclose(g2, d2s, atol=1e-4)
    tau = np.linspace(-0.5, 2.5, 37, dtype=np.float32)
    _, _, gi, (s, _, _) = _np(autodiff(tau))
    np.testing.assert_allclose(gi, s, atol=1e-6)
    np.testing.assert_allclose(R.quintic_integral(jnp.array([1.0, 3.0])), [0.5, 2.5])


def _central(task, field, params, t, h, order):
    """Central finite difference (float64 arithmetic) of one field, draw i at t[i, :]."""
    f = lambda s: getattr(_eval_each(task, params, s), field).astype(np.float64)  # noqa: E731
    if order == 1:
        return (f(t + h) - f(t - h)) / (2 * h)
    return (f(t + h) - 2 * f(t) + f(t - h)) / h**2


def test_velocity_rest_to_rest_and_holds_peak(key):
    """Task 2, 256 fresh draws: xdot_des is 0 before t_start and after the second ramp,
    with zero derivative (acceleration) at both ends by autodiff (1 ms inside) and by
    central differences (h = 1 ms); a linear or cubic ramp would give |v|/T_ramp or
    1.5 |v|/T_ramp >= 0.08 m/s^2 there. It equals v through the hold, peaks in
    acceleration at 1.875 v / T_ramp, and the distance is v (T_ramp + T_hold)."""
    task = R.make_task("velocity")
    p = _sample(task, key)
    v, t0, tr, th = (a.astype(np.float64) for a in p)
    ends = np.stack([t0, t0 + 2 * tr + th], 1)  # (256, 2)
    assert np.abs(_central(task, "xdot", p, ends, 1e-3, 1)).max() < 2e-3
    for e in (-1e-3, 1e-3):
        assert np.abs(_d_dt(task, "xdot", 1, p, ends + e)).max() < 1e-3
    assert np.abs(_eval_each(task, p, ends + [-0.01, 0.01]).xdot).max() == 0.0
    hold = (t0 + tr)[:, None] + th[:, None] * np.linspace(0, 1, 9)
    np.testing.assert_allclose(_eval_each(task, p, hold).xdot, np.repeat(v[:, None], 9, 1),
                               rtol=1e-6, atol=1e-7)
    final = _eval_each(task, p, np.full((N, 2), EPISODE)).x[:, 0]
    np.testing.assert_allclose(final, v * (tr + th), rtol=1e-5, atol=1e-6)
    peak = _d_dt(task, "xdot", 1, p, np.stack([t0 + tr / 2, t0 + 1.5 * tr + th], 1))
    np.testing.assert_allclose(peak, np.stack([1.875 * v / tr, -1.875 * v / tr], 1), rtol=1e-4)


def test_position_rest_to_rest_and_reaches_distance(key):
    """Task 3, 256 fresh draws: x_des goes from 0 to D and xdot_des = 0; dx/dt and
    d2x/dt2 vanish at both ends: autodiff 1 ms inside (|d2x| <= 60 |D| 1e-3 / T^3 < 0.02),
    and central differences with h = 10 ms (truncation 10 |D| h / T^3 <= 0.02 m/s^2,
    against 6 |D| / T^2 >= 0.07 for a cubic blend)."""
    task = R.make_task("position")
    p = _sample(task, key)
    d, t0, dur = (a.astype(np.float64) for a in p)
    ends = np.stack([t0, t0 + dur], 1)
    np.testing.assert_array_equal(_eval_each(task, p, np.stack([t0 - 0.5, t0], 1)).x, 0.0)
    done = _eval_each(task, p, np.stack([t0 + dur, np.full(N, EPISODE)], 1)).x
    np.testing.assert_allclose(done, np.stack([d, d], 1), rtol=1e-6)
    assert np.abs(_central(task, "x", p, ends, 1e-2, 1)).max() < 1e-2
    assert np.abs(_central(task, "x", p, ends, 1e-2, 2)).max() < 0.03
    for e in (-1e-3, 1e-3):
        assert np.abs(_d_dt(task, "x", 1, p, ends + e)).max() < 1e-3
        assert np.abs(_d_dt(task, "x", 2, p, ends + e)).max() < 0.03
    mid = _d_dt(task, "x", 1, p, np.stack([t0 + dur / 2, t0 + dur / 2], 1))
    np.testing.assert_allclose(mid[:, 0], 1.875 * d / dur, rtol=1e-4)
    ref = _eval_grid(task, p, TICKS)
    assert np.abs(ref.xdot).max() == 0.0 and np.abs(ref.yaw).max() == 0.0


# ------------------------------------------------------------------ 3. exact integrals


def _trapezoid_gap(rate, value, dt=1e-3):
    """Largest gap between the cumulative trapezoid (float64) of rate and value."""
    rate = rate.astype(np.float64)
    steps = 0.5 * (rate[:, 1:] + rate[:, :-1]) * dt
    integral = np.concatenate([np.zeros((rate.shape[0], 1)), np.cumsum(steps, 1)], 1)
    return np.abs(integral - value.astype(np.float64)).max()


@pytest.mark.parametrize("name", ["velocity", "human"])
def test_closed_form_integrals_match_trapezoid(name, key):
    """x_des (and yaw_des) equal the 1 ms trapezoid integral of xdot_des (yawdot_des) to
    1e-4 m (rad) over the whole episode, 256 fresh draws. Trapezoid error <=
    dt^2/12 int |x'''| ~ 1e-6 m; the paper's 100 Hz Euler sum would be off ~5 mm."""
    task = R.make_task(name)
    ref = _eval_grid(task, _sample(task, key), FINE)
    gaps = _trapezoid_gap(ref.xdot, ref.x), _trapezoid_gap(ref.yawdot, ref.yaw)
    assert max(gaps) < 1e-4, gaps
    if name == "human":
        assert np.abs(ref.yaw).max() > 0.1  # yaw really commanded


def test_human_commands_are_blended_and_reached(key):
    """Human, 256 fresh draws: each command is reached when its quintic blend ends and
    held until the next switch; no instantaneous steps (1 ms changes stay below
    1.875 |dv| / blend * 1 ms); over many draws commands include exact zeros, reversals
    and big speed changes."""
    task = R.make_task("human")
    assert task.commands_yaw and not R.make_task("velocity").commands_yaw
    p = _sample(task, key)
    assert p.speed.shape == (N, task.n_segments)
    ends = np.concatenate([p.t_switch[:, 1:], np.full((N, 1), task.motion_end)], 1)
    for t in (p.t_switch + p.blend, ends - 1e-4):
        got = _eval_each(task, p, t)
        np.testing.assert_allclose(got.xdot, p.speed, atol=1e-5)
        np.testing.assert_allclose(got.yawdot, p.yaw_rate, atol=1e-5)
    bound = np.max(1.875 * np.abs(np.diff(p.speed, prepend=0.0, axis=1)) / p.blend, axis=1)
    xdot = _eval_grid(task, p, FINE).xdot
    assert np.all(np.abs(np.diff(xdot, axis=1)).max(1) <= bound * 1e-3 * 1.01 + 1e-6)
    speed = p.speed
    assert (speed[:, :-1] == 0).any() and (speed[:, 1:] * speed[:, :-1] < 0).any()
    assert (np.abs(np.diff(speed, axis=1)) > 0.6).any()


# ------------------------------------------------------------------ 4. draws and ranges


def _check_range(values, lo_hi, what):
    """All within [lo, hi] (float32 slack), and the draws spread over the range."""
    lo, hi = lo_hi
    assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6, what
    assert values.min() < lo + 0.05 * (hi - lo) and values.max() > hi - 0.05 * (hi - lo), what


def _check_rest_after(task, params, t_from):
    """From t_from to the episode's end: no velocity/yaw-rate command, x and yaw fixed
    (to float32 rounding of the closed-form sums, whose terms reach ~20 m)."""
    ref = _eval_grid(task, params, np.linspace(t_from, task.episode_time, len(TICKS)))
    assert np.abs(ref.xdot).max() < 1e-6 and np.abs(ref.yawdot).max() < 1e-6
    assert np.abs(ref.x - ref.x[:, :1]).max() < 1e-4
    assert np.abs(ref.yaw - ref.yaw[:, :1]).max() < 1e-4


def test_velocity_draws_within_ranges_and_redrawn(key):
    task = R.make_task("velocity")
    p = _sample(task, key)
    _check_range(np.abs(p.speed), task.speed, "speed")
    assert 0.35 < np.mean(p.speed > 0) < 0.65  # 4.8 sigma
    _check_range(p.t_start, task.start_time, "t_start")
    _check_range(p.t_ramp, task.ramp_time, "t_ramp")
    _check_range(p.t_hold, task.hold_time, "t_hold")
    assert np.max(p.t_start + 2 * p.t_ramp + p.t_hold) <= 0.8 * EPISODE + 1e-5
    assert len(np.unique(p.speed)) > N - 5  # float32 draws may collide, rarely
    _check_rest_after(task, p, 0.8 * EPISODE)


def test_position_draws_within_ranges_and_redrawn(key):
    task = R.make_task("position")
    p = _sample(task, key)
    _check_range(np.abs(p.distance), task.distance, "distance")
    assert 0.35 < np.mean(p.distance > 0) < 0.65
    _check_range(p.t_start, task.start_time, "t_start")
    _check_range(p.duration, task.move_time, "duration")
    assert np.max(p.t_start + p.duration) <= 0.8 * EPISODE + 1e-5
    assert len(np.unique(p.distance)) > N - 5
    _check_rest_after(task, p, 0.8 * EPISODE)


def test_human_draws_within_ranges_and_redrawn(key):
    """Commands in range (last one a stop), about p_zero of them exactly zero (4 sigma
    bands), segments at least min_segment long and ending by 80% of the episode, blends
    within [blend lo, segment] and at least the max_accel length where the segment
    allows."""
    task = R.make_task("human")
    p = _sample(task, key)
    speed, yaw_rate = p.speed[:, :-1], p.yaw_rate[:, :-1]
    assert np.all(p.speed[:, -1] == 0) and np.all(p.yaw_rate[:, -1] == 0)
    _check_range(speed[speed != 0], task.human_speed, "speed")
    _check_range(yaw_rate[yaw_rate != 0], task.human_yaw_rate, "yaw rate")
    assert abs(np.mean(speed == 0) - task.p_zero_speed) < 0.05
    assert abs(np.mean(yaw_rate == 0) - task.p_zero_yaw_rate) < 0.05
    _check_range(p.t_switch[:, 0], task.start_time, "t_start")
    durations = np.diff(np.concatenate([p.t_switch, np.full((N, 1), 8.0)], 1), axis=1)
    assert durations.min() >= task.min_segment - 1e-5
    assert durations.max() > 1.5  # random durations, not a fixed grid
    assert np.all(p.blend >= task.blend_time[0] - 1e-6) and np.all(p.blend <= durations + 1e-5)
    need = 1.875 * np.abs(np.diff(p.speed, prepend=0.0, axis=1)) / task.max_accel
    assert np.all(p.blend >= np.minimum(need, durations) - 1e-5)
    assert len(np.unique(p.t_switch[:, 1])) > N - 5
    _check_rest_after(task, p, 0.8 * EPISODE)


def test_different_keys_give_different_profiles(key):
    """Draws differ between keys (and between the envs of one batch), repeat per key."""
    k1, k2 = jax.random.split(key)
    for name in ("velocity", "position", "human"):
        task = R.make_task(name)
        a, b, same = (_eval_grid(task, _sample(task, k), TICKS).x for k in (k1, k2, k1))
        assert np.abs(a - b).max(1).min() > 1e-3, name
        assert np.abs(a[1:] - a[:-1]).max(1).min() > 1e-3, name
        np.testing.assert_array_equal(a, same)


@pytest.mark.parametrize("name", ["velocity", "position", "human"])
def test_short_episode_motion_ends_by_80_percent(name, key):
    """A 3 s episode cannot hold the default ranges: times shrink to end by 2.4 s."""
    task = R.make_task(name, episode_time=3.0)
    _check_rest_after(task, _sample(task, key), 2.4)
    _check_rest_after(task, _tile(task.nominal()), 2.4)
    assert np.abs(_eval_grid(task, _tile(task.nominal()), TICKS * 0.3).x).max() > 0.1


def test_nominal_is_fixed_and_moves():
    for name in ("velocity", "position", "human"):
        a, b = (_eval_grid(tk, _tile(tk.nominal()), TICKS).x
                for tk in (R.make_task(name), R.make_task(name)))
        np.testing.assert_array_equal(a, b)
        assert np.abs(a).max() > 0.1, name  # the fitted ranges move 0.047-0.228 m (Task 3)
    human = R.make_task("human")
    _check_rest_after(human, _tile(human.nominal()), 8.0)


# ------------------------------------------------------------------ 5. CSV files

HEAD = "t,x_des,xdot_des"


@pytest.mark.parametrize("text, expected", [
    ("0,0,0\n1,1,1\n", "no header row (first line is numbers)"),
    (f"{HEAD}\n0,0,0\n1.30,1,0\n1.20,1,0\n", "line 4: time goes back (1.20 after 1.30)"),
    (f"{HEAD}\n0,0,0\n1.3,1,0\n1.3,1,0\n", "line 4: time repeats (1.3 after 1.3)"),
    (f"{HEAD}\n0,nan,0\n1,1,0\n", "line 2: 'nan' in column x_des is not a finite number"),
    (f"{HEAD}\n0,0,0\n1,1,inf\n", "line 3: 'inf' in column xdot_des is not a finite number"),
    (f"{HEAD}\n0,0,0\n1,1,fast\n", "line 3: 'fast' in column xdot_des is not a number"),
    ("t,x_des\n0,0\n1,1\n", "missing column 'xdot_des' (header has t, x_des)"),
    (f"{HEAD}\n0,0,0\n", "needs at least 2 data rows, found 1"),
    (f"{HEAD},yaw_dse\n0,0,0,0\n1,1,0,0\n", "line 1: unknown column 'yaw_dse'"),
    (f"{HEAD},t\n0,0,0,0\n1,1,0,0\n", "line 1: column 't' appears twice"),
    (f"{HEAD}\n0,0,0\n\n1,1\n", "line 4: 2 values, but the header has 3 columns"),
    ("", "empty file"),
])
def test_malformed_csv_raises_one_line(tmp_path, text, expected):
    path = tmp_path / "cmds.csv"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        R.make_task(f"file:{path}")
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and expected in msg, msg
    assert "\n" not in msg


def test_missing_csv_file(tmp_path):
    path = tmp_path / "nope.csv"
    with pytest.raises(ValueError, match=r"nope\.csv: cannot read file") as err:
        R.make_task(f"file:{path}")
    assert "\n" not in str(err.value)


def test_csv_round_trip_with_yaw(tmp_path):
    """At its own times the file task returns the file's values; linear in between;
    held after the last row; yawdot_des is the slope of yaw_des; commands_yaw True."""
    path, d = _good_csv(tmp_path, yaw=True)
    task = R.make_task(f"file:{path}")
    assert task.commands_yaw
    # rows' own times, half way between rows 2 and 3 (t = 0.875: x = 0.25, yaw = 0.35,
    # yaw slope 0.3 / 0.75 = 0.4 rad/s), t = 1.5 (slope -0.4) and after the end (held)
    t = np.concatenate([d["t"], [0.875, 1.5, 5.0]])
    ref = _np(jax.jit(task.__call__)(task.nominal(), jnp.asarray(t, jnp.float32)))
    for got, want in ((ref.x, d["x_des"]), (ref.xdot, d["xdot_des"]), (ref.yaw, d["yaw_des"])):
        np.testing.assert_allclose(got[:4], want, atol=1e-6)
    np.testing.assert_allclose([ref.x[4], ref.yaw[4], ref.yawdot[4]], [0.25, 0.35, 0.4],
                               atol=1e-6)
    np.testing.assert_allclose(ref.yawdot[5], -0.4, atol=1e-6)
    np.testing.assert_allclose([ref.x[6], ref.xdot[6], ref.yaw[6], ref.yawdot[6]],
                               [0.7, 0, 0.2, 0], atol=1e-6)


def test_csv_without_yaw_and_hash_follows_content(tmp_path):
    path, d = _good_csv(tmp_path, yaw=False)
    task = R.make_task(f"file:{path}")
    assert not task.commands_yaw
    ref = _np(jax.jit(task.__call__)(task.nominal(), jnp.linspace(-1.0, 3.0, 41)))
    assert np.abs(ref.yaw).max() == 0 and np.abs(ref.yawdot).max() == 0
    again = R.make_task(f"file:{path}")
    assert again == task and hash(again) == hash(task)
    path.write_text(path.read_text().replace("0.7", "0.9"))
    changed = R.make_task(f"file:{path}")
    assert changed != task  # a jit cache keyed on the Task cannot serve stale data
    np.testing.assert_allclose(_eval_grid(changed, _tile(changed.nominal()), TICKS).x[0, -1],
                               0.9, atol=1e-6)


# ------------------------------------------------------------------ 6. names


@pytest.mark.parametrize("name", ["velocty", "", "Balance", "csv:x.csv"])
def test_make_task_rejects_unknown_name(name):
    with pytest.raises(ValueError) as err:
        R.make_task(name)
    assert str(err.value) == (f"unknown task {name!r}; choose one of balance, velocity, "
                              "position, human, file:PATH.csv")


def test_replaced_tasks_are_checked_too():
    """dataclasses.replace (how ranges are changed) runs the same checks."""
    task = R.make_task("velocity")
    assert dataclasses.replace(task, speed=(0.5, 0.5)).speed == (0.5, 0.5)
    with pytest.raises(ValueError, match="unknown task 'run'"):
        dataclasses.replace(task, name="run")
    with pytest.raises(ValueError, match="n_segments >= 2"):
        dataclasses.replace(task, n_segments=1)
    with pytest.raises(ValueError, match=r"speed = \(1.0, 0.2\) needs lo <= hi"):
        dataclasses.replace(task, speed=(1.0, 0.2))
    with pytest.raises(ValueError, match="must be > 0"):
        dataclasses.replace(task, blend_time=(0.0, 0.5))
    assert R.TASK_NAMES == ("balance", "velocity", "position", "human")
