"""Desired trajectories (the tasks of the paper's experiments) as pure JAX functions.

The paper's figure "Experiments in MuJoCo Simulation" (``\\label{figMujoco}``; Fig. 3 in
the LaTeX source's order) defines the tasks, and its Section IV-B the human test:

- ``balance``  (Task 1): balance at a fixed point, x_des = xdot_des = 0.
- ``velocity`` (Task 2): "a 5th-order velocity trajectory is given as an input xdot_des",
  x_des its integral. The paper integrates with Euler steps (x_des += xdot_des * dt);
  here x_des is the exact integral in closed form, so it is a pure function of t.
- ``position`` (Task 3): "a 5th-order position trajectory is given as an input x_des
  (xdot_des = 0)".
- ``human``: irregular, teleoperation-like commands standing in for the recorded HMI
  body tilt/twist (Section IV-B), mapped to forward speed and yaw rate.
- ``file:PATH.csv``: recorded commands read from a CSV file with a header naming the
  columns t, x_des, xdot_des and optionally yaw_des (format and checks: :func:`load_csv`),
  interpolated linearly in t and held after the last row; nothing is drawn per episode.

Every task is a frozen (hashable) :class:`Task`. ``task.sample(key)`` draws the
per-episode reference parameters (a NamedTuple of float32 arrays whose structure and
shapes are fixed per task, so it vmaps); ``task(params, t)`` evaluates the
:class:`Reference` at time ``t`` (s). Both are pure and jit/vmap-able::

    task = make_task("velocity")
    params = sample_batch(task, key, 4096)            # one draw per env, each episode
    ref = jax.jit(jax.vmap(task))(params, t)          # t: (4096,) times in s

``t`` may also be an array of any shape against one unbatched draw (it broadcasts).
Pitch references are zero in every task (theta_des = thetadot_des = 0, figure caption).
Ranges are fields of :class:`Task`; change them with ``dataclasses.replace``.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import math
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

TASK_NAMES = ("balance", "velocity", "position", "human")
FILE_PREFIX = "file:"
CSV_REQUIRED = ("t", "x_des", "xdot_des")
CSV_OPTIONAL = ("yaw_des",)
QUINTIC_PEAK_SLOPE = 1.875  # max of ds/dtau, at tau = 1/2: 30/4 - 60/8 + 30/16

F32 = jnp.float32


class Reference(NamedTuple):
    """Desired values at time t (each a scalar array, or batched like t)."""

    x: jax.Array  # x_des (m), wheel position along the heading
    xdot: jax.Array  # xdot_des (m/s)
    yaw: jax.Array  # yaw_des (rad), unwrapped (the yaw PD wraps the error)
    yawdot: jax.Array  # yawdot_des (rad/s)


class NoParams(NamedTuple):
    """Reference parameters of tasks that draw nothing (balance, file)."""

    dummy: jax.Array  # (), always 0


class VelocityParams(NamedTuple):
    """Task 2: rest -> quintic ramp to ``speed`` -> hold -> quintic ramp -> rest."""

    speed: jax.Array  # () peak speed v (m/s), signed
    t_start: jax.Array  # () start of the first ramp (s)
    t_ramp: jax.Array  # () duration of each ramp (s)
    t_hold: jax.Array  # () time at the peak speed (s)


class PositionParams(NamedTuple):
    """Task 3: x_des = distance * quintic((t - t_start) / duration)."""

    distance: jax.Array  # () D (m), signed
    t_start: jax.Array  # () (s)
    duration: jax.Array  # () T (s)


class HumanParams(NamedTuple):
    """Human-like commands: segment i starts at ``t_switch[i]`` and blends, with the
    quintic over ``blend[i]`` s, from the previous command to (speed[i], yaw_rate[i]).
    Shapes (n_segments,); the last segment commands (0, 0): the operator stops."""

    t_switch: jax.Array  # (n,) s, increasing
    speed: jax.Array  # (n,) m/s
    yaw_rate: jax.Array  # (n,) rad/s
    blend: jax.Array  # (n,) s, blend[i] <= t_switch[i + 1] - t_switch[i]


RefParams = NoParams | VelocityParams | PositionParams | HumanParams


def quintic(tau) -> tuple[jax.Array, jax.Array, jax.Array]:
    """5th-order rest-to-rest blend s = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] and its
    derivatives ds/dtau, d2s/dtau2; clamped outside (s = 0 before, 1 after, derivatives
    0). s, ds and d2s vanish at tau = 0 and ds, d2s at tau = 1 (rest to rest)."""
    u = jnp.clip(jnp.asarray(tau, F32), 0.0, 1.0)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    d2s = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, d2s


def quintic_integral(tau) -> jax.Array:
    """Integral of the clamped quintic from -inf to tau: 0 before 0,
    2.5 tau^4 - 3 tau^5 + tau^6 on [0, 1] (1/2 at tau = 1), tau - 1/2 after."""
    tau = jnp.asarray(tau, F32)
    u = jnp.clip(tau, 0.0, 1.0)
    return u**4 * (2.5 - 3.0 * u + u**2) + jnp.maximum(tau - 1.0, 0.0)


def blended_steps(t, t_on, jump, blend) -> tuple[jax.Array, jax.Array]:
    """Sum of quintic-blended steps and its exact integral over time.

    value(t) = sum_i jump_i * s((t - t_on_i) / blend_i) and
    integral(t) = sum_i jump_i * blend_i * S((t - t_on_i) / blend_i), S = quintic_integral.
    ``t_on``, ``jump``, ``blend``: (n,); ``t``: any shape; results have t's shape.
    """
    tau = (t[..., None] - t_on) / blend
    s, _, _ = quintic(tau)
    return jnp.sum(jump * s, -1), jnp.sum(jump * blend * quintic_integral(tau), -1)


def _uniforms(key, shape) -> jax.Array:
    """All uniform [0, 1) numbers of one draw from a single PRNG call (one threefry op
    keeps the vmapped sampler quick to compile)."""
    return jax.random.uniform(key, shape, F32)


def _scale(u, lo_hi) -> jax.Array:
    """Map uniform [0, 1) to uniform [lo, hi)."""
    return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u


def _sign(u) -> jax.Array:
    """+1 or -1 with probability 1/2 each."""
    return jnp.where(u < 0.5, 1.0, -1.0).astype(F32)


def _mid(lo_hi) -> float:
    return 0.5 * (lo_hi[0] + lo_hi[1])


def _f32(*xs):
    return tuple(jnp.asarray(x, F32) for x in xs)


@dataclasses.dataclass(frozen=True)
class Task:
    """One task: its name, episode length and the ranges of its per-episode draws.

    Ranges are (lo, hi) and drawn uniformly. Motion always ends by ``end_fraction *
    episode_time`` and the reference rests afterwards: with the default 10 s episode the
    ranges below already fit (velocity ends by 1.5 + 2 * 2.5 + 1.5 = 8.0 s, position by
    1.5 + 5 = 6.5 s, human segments are laid out to end at 8 s); for shorter episodes all
    times of a draw (start, ramps, holds, segments, blends) shrink by one common factor.
    """

    name: str  # 'balance' | 'velocity' | 'position' | 'human' | 'file:PATH.csv'
    episode_time: float = 10.0  # s (1000 control ticks at 100 Hz)
    end_fraction: float = 0.8  # motion ends by this fraction of the episode
    start_time: tuple[float, float] = (0.5, 1.5)  # s, first motion (velocity, position, human)
    # Task 2 (velocity). The peak-speed range is fitted on the LQR's Task 2 velocity RMSE
    # of the paper's Table II (experiments/lqr_calibration.py: 0.2594 x the first (0.2, 1.0))
    speed: tuple[float, float] = (0.0519, 0.2594)  # |v| (m/s); sign drawn 50/50
    ramp_time: tuple[float, float] = (1.0, 2.5)  # s, each quintic ramp 0 -> v and v -> 0
    hold_time: tuple[float, float] = (0.0, 1.5)  # s at the peak speed
    # Task 3 (position). The distance range is fitted on the LQR's Task 3 velocity RMSE
    # (experiments/lqr_calibration.py: about 0.152 x the first (0.3, 1.5))
    distance: tuple[float, float] = (0.0466, 0.2282)  # |D| (m); sign drawn 50/50
    move_time: tuple[float, float] = (2.0, 5.0)  # s, duration T of the quintic
    # human
    n_segments: int = 8  # commands per episode, the last one a stop (0, 0)
    human_speed: tuple[float, float] = (-0.8, 0.8)  # m/s, forward speed of a segment
    human_yaw_rate: tuple[float, float] = (-0.8, 0.8)  # rad/s, yaw rate of a segment
    p_zero_speed: float = 0.25  # probability that a segment's speed is exactly 0
    p_zero_yaw_rate: float = 0.4  # probability that a segment's yaw rate is exactly 0
    blend_time: tuple[float, float] = (0.2, 0.6)  # s, HMI move between two commands
    max_accel: float = 4.0  # m/s^2: blends lengthen so 1.875 |dv| / blend <= this ...
    min_segment: float = 0.6  # s: ... but never beyond the segment, which lasts >= this
    # derived (not init arguments)
    commands_yaw: bool = dataclasses.field(init=False, default=False)  # yaw references used
    csv_digest: str = dataclasses.field(init=False, default="", repr=False)  # file content
    csv_table: dict | None = dataclasses.field(
        init=False, default=None, compare=False, hash=False, repr=False)

    def __post_init__(self):
        if self.name not in TASK_NAMES and not self.name.startswith(FILE_PREFIX):
            raise ValueError(f"unknown task {self.name!r}; choose one of "
                             f"{', '.join(TASK_NAMES)}, {FILE_PREFIX}PATH.csv")
        if not self.episode_time > 0 or not 0 < self.end_fraction <= 1:
            raise ValueError(f"task {self.name!r}: need episode_time > 0 and "
                             f"0 < end_fraction <= 1")
        if self.n_segments < 2:
            raise ValueError(f"task {self.name!r}: need n_segments >= 2")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple) and not value[0] <= value[1]:
                raise ValueError(f"task {self.name!r}: {f.name} = {value} needs lo <= hi")
        if min(self.ramp_time[0], self.move_time[0], self.blend_time[0]) <= 0:
            raise ValueError(f"task {self.name!r}: ramp, move and blend times must be > 0")
        yaw = self.name == "human"
        if self.is_file:
            table, digest = load_csv(self.name[len(FILE_PREFIX):])
            object.__setattr__(self, "csv_table", table)
            object.__setattr__(self, "csv_digest", digest)
            yaw = "yaw_des" in table
        object.__setattr__(self, "commands_yaw", yaw)

    @property
    def is_file(self) -> bool:
        return self.name.startswith(FILE_PREFIX)

    @property
    def motion_end(self) -> float:
        """Time (s) by which every drawn motion has ended."""
        return self.end_fraction * self.episode_time

    def sample(self, key) -> RefParams:
        """Per-episode reference parameters, drawn within the ranges above (re-draw at
        every reset)."""
        if self.name == "velocity":
            return _sample_velocity(self, key)
        if self.name == "position":
            return _sample_position(self, key)
        if self.name == "human":
            return _sample_human(self, key)
        return NoParams(jnp.zeros((), F32))

    def nominal(self) -> RefParams:
        """A fixed, representative draw (deterministic evaluation, plots): range
        midpoints (positive direction) for velocity and position, a scripted command
        sequence with holds, a reversal and turns for human."""
        return _nominal(self)

    def __call__(self, params: RefParams, t) -> Reference:
        """The desired values at time ``t`` (s); pure, jit/vmap-able."""
        t = jnp.asarray(t, F32)
        if self.name == "velocity":
            return _eval_velocity(params, t)
        if self.name == "position":
            return _eval_position(params, t)
        if self.name == "human":
            return _eval_human(params, t)
        if self.is_file:
            return _eval_table(self.csv_table, t)
        z = jnp.zeros_like(t)
        return Reference(z, z, z, z)


@functools.partial(jax.jit, static_argnums=0)
def _nominal(task: Task) -> RefParams:
    """Task.nominal, jitted once per task (one small compile, not one per eager op)."""
    if task.name == "velocity":
        return _fit_velocity(task, *_f32(_mid(task.speed), _mid(task.start_time),
                                         _mid(task.ramp_time), _mid(task.hold_time)))
    if task.name == "position":
        return _fit_position(task, *_f32(_mid(task.distance), _mid(task.start_time),
                                         _mid(task.move_time)))
    if task.name == "human":
        return _nominal_human(task)
    return NoParams(jnp.zeros((), F32))


def make_task(name: str, episode_time: float = 10.0) -> Task:
    """The task called ``name`` with the default ranges (see :class:`Task`)."""
    return Task(name=name, episode_time=float(episode_time))


def sample_batch(task: Task, key, n: int) -> RefParams:
    """``n`` independent draws of ``task.sample`` (leading axis n)."""
    return jax.vmap(task.sample)(jax.random.split(key, n))


# ---------------------------------------------------------------- Task 2: velocity


def _fit_velocity(task: Task, v, t0, tr, th) -> VelocityParams:
    """Shrink all times by one factor if the motion would end after ``motion_end``."""
    f = jnp.minimum(1.0, task.motion_end / (t0 + 2.0 * tr + th))
    return VelocityParams(v, t0 * f, tr * f, th * f)


def _sample_velocity(task: Task, key) -> VelocityParams:
    """|v|, t_start, T_ramp, T_hold uniform in their ranges; direction 50/50."""
    u = _uniforms(key, (5,))
    return _fit_velocity(task, _sign(u[0]) * _scale(u[1], task.speed),
                         _scale(u[2], task.start_time), _scale(u[3], task.ramp_time),
                         _scale(u[4], task.hold_time))


def _eval_velocity(p: VelocityParams, t) -> Reference:
    """xdot_des = v [s((t - t0)/Tr) - s((t - t0 - Tr - Th)/Tr)]; x_des its exact
    integral, v (Tr + Th) at the end."""
    t_on = jnp.stack([p.t_start, p.t_start + p.t_ramp + p.t_hold])
    jump = jnp.stack([p.speed, -p.speed])
    blend = jnp.stack([p.t_ramp, p.t_ramp])
    xdot, x = blended_steps(t, t_on, jump, blend)
    z = jnp.zeros_like(x)
    return Reference(x, xdot, z, z)


# ---------------------------------------------------------------- Task 3: position


def _fit_position(task: Task, d, t0, dur) -> PositionParams:
    f = jnp.minimum(1.0, task.motion_end / (t0 + dur))
    return PositionParams(d, t0 * f, dur * f)


def _sample_position(task: Task, key) -> PositionParams:
    """|D|, t_start, T uniform in their ranges; direction 50/50."""
    u = _uniforms(key, (4,))
    return _fit_position(task, _sign(u[0]) * _scale(u[1], task.distance),
                         _scale(u[2], task.start_time), _scale(u[3], task.move_time))


def _eval_position(p: PositionParams, t) -> Reference:
    """x_des = D s((t - t0) / T) and xdot_des = 0, as the paper's Task 3 says."""
    s, _, _ = quintic((t - p.t_start) / p.duration)
    x = p.distance * s
    z = jnp.zeros_like(x)
    return Reference(x, z, z, z)


# ---------------------------------------------------------------- human


def _commands(u_value, u_zero, lo_hi, p_zero) -> jax.Array:
    """Commands uniform in lo_hi, each exactly 0 with probability p_zero, the last 0."""
    return jnp.where(u_zero < p_zero, 0.0, _scale(u_value, lo_hi)).at[-1].set(0.0)


def _human_params(task: Task, t0, durations, speed, yaw_rate, blend) -> HumanParams:
    """Lengthen blends to respect ``max_accel``, cap them at their segment, and shrink
    all times by one factor if the last segment would end after ``motion_end``."""
    dv = jnp.abs(jnp.diff(speed, prepend=0.0))
    blend = jnp.minimum(jnp.maximum(blend, QUINTIC_PEAK_SLOPE * dv / task.max_accel),
                        durations)
    t_switch = t0 + jnp.cumsum(durations) - durations
    f = jnp.minimum(1.0, task.motion_end / (t0 + jnp.sum(durations)))
    return HumanParams(t_switch * f, speed, yaw_rate, blend * f)


def _sample_human(task: Task, key) -> HumanParams:
    """Segment durations: ``min_segment`` plus a flat-Dirichlet share of the time left
    between t_start and ``motion_end``; commands and blends uniform in their ranges."""
    n = task.n_segments
    u = _uniforms(key, (7 * n,)).reshape(7, n)
    t0 = _scale(u[0, 0], task.start_time)
    span = jnp.maximum(task.motion_end - t0, n * task.min_segment)
    w = -jnp.log1p(-u[1])  # exponential(1): normalised, a flat Dirichlet share
    durations = task.min_segment + (span - n * task.min_segment) * w / jnp.sum(w)
    return _human_params(task, t0, durations,
                         _commands(u[2], u[3], task.human_speed, task.p_zero_speed),
                         _commands(u[4], u[5], task.human_yaw_rate, task.p_zero_yaw_rate),
                         _scale(u[6], task.blend_time))


_HUMAN_SCRIPT = (  # (speed m/s, yaw rate rad/s, relative duration): go, speed up and
    (0.4, 0.0, 1.0), (0.8, 0.3, 1.5), (0.0, 0.0, 1.0), (-0.5, 0.0, 1.2),  # turn, stop,
    (-0.5, -0.6, 0.8), (0.0, 0.6, 1.0), (0.6, 0.0, 1.3), (0.3, -0.4, 1.0))  # back, turn


def _nominal_human(task: Task) -> HumanParams:
    """The script above (cycled to ``n_segments``, last command a stop, commands clipped
    to their ranges), spread over [mid start_time, motion_end] with mid blends."""
    n = task.n_segments
    rows = np.array([_HUMAN_SCRIPT[i % len(_HUMAN_SCRIPT)] for i in range(n)], np.float32)
    rows[-1, :2] = 0.0
    t0 = _mid(task.start_time)
    span = max(task.motion_end - t0, n * task.min_segment)
    durations = task.min_segment + (span - n * task.min_segment) * rows[:, 2] / rows[:, 2].sum()
    blend = np.full(n, _mid(task.blend_time))
    speed = np.clip(rows[:, 0], *task.human_speed)
    yaw_rate = np.clip(rows[:, 1], *task.human_yaw_rate)
    return _human_params(task, *_f32(t0, durations, speed, yaw_rate, blend))


def _eval_human(p: HumanParams, t) -> Reference:
    """Quintic-blended command steps; x_des and yaw_des their exact integrals."""
    dv = jnp.diff(p.speed, prepend=0.0)
    dw = jnp.diff(p.yaw_rate, prepend=0.0)
    xdot, x = blended_steps(t, p.t_switch, dv, p.blend)
    yawdot, yaw = blended_steps(t, p.t_switch, dw, p.blend)
    return Reference(x, xdot, yaw, yawdot)


# ---------------------------------------------------------------- file:PATH.csv


def _eval_table(table: dict, t) -> Reference:
    """Linear interpolation in t, held at the first/last row outside the file's times;
    yawdot_des is the slope of the piecewise-linear yaw_des (0 outside, or no yaw)."""
    ts = table["t"]
    x = jnp.interp(t, ts, table["x_des"])
    xdot = jnp.interp(t, ts, table["xdot_des"])
    if "yaw_des" not in table:
        z = jnp.zeros_like(x)
        return Reference(x, xdot, z, z)
    yaw = jnp.interp(t, ts, table["yaw_des"])
    slope = np.diff(table["yaw_des"]) / np.diff(ts)
    i = jnp.clip(jnp.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2)
    inside = (t >= ts[0]) & (t < ts[-1])
    return Reference(x, xdot, yaw, jnp.where(inside, jnp.asarray(slope, F32)[i], 0.0))


def _csv_error(path: str, where: int | None, problem: str) -> ValueError:
    """A one-line ValueError "PATH: line N: problem" (N = 1-based line of the file)."""
    at = f"line {where}: " if where is not None else ""
    return ValueError(f"{path}: {at}{problem}".replace("\n", " ").replace("\r", " "))


def _short(text: str) -> str:
    return repr(text if len(text) <= 30 else text[:27] + "...")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_rows(path: str) -> list[tuple[int, list[str]]]:
    """Non-blank CSV rows as (1-based file line, stripped fields)."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise _csv_error(path, None, f"cannot read file ({getattr(e, 'strerror', None) or e})") from None
    reader = csv.reader(text.splitlines())
    rows = []
    for fields in reader:
        fields = [f.strip() for f in fields]
        if any(fields):
            rows.append((reader.line_num, fields))
    return rows


def _check_header(path: str, line: int, header: list[str]) -> None:
    allowed = CSV_REQUIRED + CSV_OPTIONAL
    if all(_is_number(h) for h in header):
        raise _csv_error(path, None, "no header row (first line is numbers); the first "
                         f"line must name the columns, e.g. {', '.join(CSV_REQUIRED)}")
    for i, h in enumerate(header):
        if h not in allowed:
            raise _csv_error(path, line, f"unknown column {_short(h)} "
                             f"(allowed: {', '.join(allowed)})")
        if h in header[:i]:
            raise _csv_error(path, line, f"column {h!r} appears twice")
    for need in CSV_REQUIRED:
        if need not in header:
            raise _csv_error(path, None, f"missing column {need!r} "
                             f"(header has {', '.join(header)})")


def _parse_value(path: str, line: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _csv_error(path, line, f"{_short(text)} in column {column} is not a number") from None
    if not math.isfinite(value):
        raise _csv_error(path, line, f"{_short(text)} in column {column} is not a finite number")
    return value


def _check_time(path: str, data: list[tuple[int, list[str]]], ti: int) -> None:
    """Strictly increasing in float32 (the precision the reference is evaluated in)."""
    for (_, prev), (line, row) in zip(data, data[1:], strict=False):
        a, b = np.float32(prev[ti]), np.float32(row[ti])
        if b < a:
            raise _csv_error(path, line, f"time goes back ({row[ti]} after {prev[ti]})")
        if b == a:
            raise _csv_error(path, line, f"time repeats ({row[ti]} after {prev[ti]}); "
                             "times must strictly increase")


def load_csv(path: str) -> tuple[dict[str, np.ndarray], str]:
    """Read recorded commands: (columns as read-only float32 arrays, content digest).

    Format: a header row naming the columns, in any order: ``t`` (s), ``x_des`` (m),
    ``xdot_des`` (m/s) and optionally ``yaw_des`` (rad); any other column is rejected
    (so a misspelt ``yaw_des`` cannot be dropped silently). Then at least 2 data rows,
    every value a finite number, ``t`` strictly increasing; blank lines are skipped.
    Problems raise a one-line ValueError "PATH: line N: problem", N being the 1-based
    line of the file (the header is line 1 when the file starts with it).
    """
    rows = _read_rows(path)
    if not rows:
        raise _csv_error(path, None, "empty file (need a header row and at least 2 data rows)")
    (hline, header), data = rows[0], rows[1:]
    _check_header(path, hline, header)
    values = []
    for line, row in data:
        if len(row) != len(header):
            raise _csv_error(path, line, f"{len(row)} values, but the header has "
                             f"{len(header)} columns")
        values.append([_parse_value(path, line, c, v) for c, v in zip(header, row, strict=True)])
    if len(values) < 2:
        raise _csv_error(path, None, f"needs at least 2 data rows, found {len(values)}")
    _check_time(path, data, header.index("t"))
    array = np.asarray(values, np.float32)
    array.flags.writeable = False
    table = {c: array[:, i] for i, c in enumerate(header)}
    digest = hashlib.sha256(b",".join(c.encode() for c in header) + array.tobytes()).hexdigest()
    return table, digest
