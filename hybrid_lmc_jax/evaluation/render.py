"""Clips of one trial: SATYRR rendered by MuJoCo's renderer, one panel per controller.

A clip shows trial 0 of an evaluation's seed (the trial ``hlmc eval --plot`` draws) run
in MuJoCo's C engine by ``deploy.Controller``: :func:`record_trace` is the loop of
:func:`hybrid_lmc_jax.evaluation.mujoco_engine.run_trial` (the ``--engine mujoco``
rollout, which agrees with MJX's to a few percent), recording qpos at every tick; the
robot stops at its fall and holds the fallen pose to the end. Every panel runs the same
trial (the same lean, references and physical case). Frames are drawn headless in an
OpenGL context of the backend :func:`gl_backend` picks (``MUJOCO_GL``; unset: EGL, else
OSMesa): a camera following the robot from the side, a floor with a grid under a sky, a
green stripe and pole at the desired position x_des, and a caption with the controller's
name, the clip's time and the position error x_des - x. GIF is written by Pillow; MP4
needs PyAV (``pip install av``), an optional package.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Iterable, Iterator, Sequence

import mujoco
import numpy as np

FORMATS = (".gif", ".mp4")
SIZE = (480, 360)  # one panel, pixels (width, height)
FPS = 25
_OFF = ("disable", "disabled", "off", "false", "0")


class RenderError(RuntimeError):
    """Rendering cannot run here (no OpenGL, no encoder): a one-line message."""


# ----------------------------------------------------------------------------- checks


def video_format(path: str) -> str:
    """".gif" or ".mp4" from ``path``'s suffix; RenderError for any other, or for .mp4
    without PyAV."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in FORMATS:
        raise RenderError(f"{path}: a clip is .gif or .mp4, not {ext or 'a name without suffix'}")
    if ext == ".mp4":
        try:
            import av  # noqa: F401
        except ImportError:
            raise RenderError(f"{path}: writing .mp4 needs PyAV (pip install av); "
                              f".gif needs nothing more") from None
    return ext


def video_options(path: str | None, compare: str | None, method: str | None,
                  size: Sequence[float] | None, fps: float):
    """((width, height), fps) of ``hlmc eval --video`` (None without it), checked before
    any rollout: the format (and its encoder), the size and rate, and an OpenGL
    backend; RenderError otherwise."""
    if path is None:
        if compare is not None:
            raise RenderError("--compare lqr renders beside the policy's clip: give --video "
                              "OUT.gif too")
        return None
    if compare == "lqr" and method == "lqr":
        raise RenderError("--compare lqr renders the LQR beside a policy: give --policy NPZ")
    video_format(path)
    out = check_size(size, fps)
    gl_backend()
    return out


def check_size(size: Sequence[float] | None, fps: float) -> tuple[tuple[int, int], int]:
    """((width, height), fps) of the options, each a whole number in range; RenderError."""
    w, h = SIZE if size is None else size
    if not all(float(v).is_integer() and 16 <= v <= 4096 for v in (w, h)):
        raise RenderError(f"--video-size must be two whole numbers of pixels in 16..4096, "
                          f"got {w:g},{h:g}")
    if not (float(fps).is_integer() and 1 <= fps <= 100):
        raise RenderError(f"--video-fps must be a whole number in 1..100, got {fps:g}")
    return (int(w), int(h)), int(fps)


def _context_class(name: str):
    if name == "egl":
        from mujoco.egl import GLContext
    elif name == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    return GLContext


def _probe(name: str):
    """The GLContext class of backend ``name`` once a small context was made with it."""
    cls = _context_class(name)
    ctx = cls(16, 16)
    if getattr(ctx, "_context", True) is None:  # glfw without a display
        raise RuntimeError("no window could be made (no display?)")
    ctx.free()
    return cls


@functools.cache
def gl_backend() -> tuple[str, type]:
    """(name, GLContext class) of the OpenGL backend: ``MUJOCO_GL`` if set, else EGL
    where it works, else OSMesa. RenderError (one line naming MUJOCO_GL) where none does."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen in _OFF:
        raise RenderError(f"MUJOCO_GL={chosen} turns rendering off; unset it or set "
                          f"MUJOCO_GL=egl (or osmesa) to render a clip")
    errors = []
    for name in (chosen,) if chosen else ("egl", "osmesa"):
        try:
            return name, _probe(name)
        except Exception as e:  # noqa: BLE001 - any failure means: not this backend
            errors.append(f"{name}: {' '.join(str(e).split())[:120] or type(e).__name__}")
    raise RenderError("no OpenGL for rendering (" + "; ".join(errors) + "); set MUJOCO_GL "
                      "to a backend that works here (egl, osmesa, or glfw with a display)")


# ----------------------------------------------------------------------------- traces


@dataclasses.dataclass(frozen=True)
class Trace:
    """One controller's run of the trial: qpos and the caption's numbers at ticks 0..n."""

    label: str
    qpos: np.ndarray  # (n + 1, nq)
    x: np.ndarray  # (n + 1,) m
    x_des: np.ndarray
    yaw: np.ndarray
    control_dt: float
    fell: bool


def record_trace(label: str, robot, cfg, raw: dict, params, draws, n_steps: int,
                 gains=None) -> Trace:
    """Trial 0 of ``draws`` run by ``deploy.Controller(raw)`` on ``robot`` (the plant of
    env config ``cfg``) in MuJoCo (the loop of ``mujoco_engine.run_trial``), qpos
    recorded at every tick until the fall; gains: the LQR gain K, or None (raw's)."""
    from hybrid_lmc_jax import deploy
    from hybrid_lmc_jax.evaluation import mujoco_engine as E

    model = E.mj_model_for(robot, params)
    ctl = deploy.Controller(E.controller_raw(raw, gains=gains), path=label)
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = draws.qpos0[0], 0.0
    m = E.measure(robot, data.qpos, data.qvel)
    rows, fell = [(data.qpos.copy(), m[0], draws.x_des[0, 0], m[4])], False
    for k in range(n_steps):
        _tick(robot, model, data, ctl, cfg, draws, k, m)
        m = E.measure(robot, data.qpos, data.qvel)
        rows.append((data.qpos.copy(), m[0], draws.x_des[0, k + 1], m[4]))
        if _fell(robot, data, cfg, m, draws.x_des[0, k + 1]):
            fell = True
            break
    q, x, xd, yaw = (np.array(c) for c in zip(*rows, strict=True))
    return Trace(label, q, x, xd, yaw, cfg.control_dt, fell)


def _tick(robot, model, data, ctl, cfg, draws, k: int, m) -> None:
    """One control tick of ``run_trial``: the controller, then n_substeps physics steps."""
    idx = robot.idx
    left, right = ctl.step(*m[:6], x_des=draws.x_des[0, k], xdot_des=draws.xdot_des[0, k],
                           yaw_des=draws.yaw_des[0, k], yawdot_des=draws.yawdot_des[0, k])
    data.ctrl[idx.act_wheel_l], data.ctrl[idx.act_wheel_r] = left, right
    if robot.plant == "satyrr":
        data.ctrl[list(idx.act_legs)] = ctl.leg_targets(0.0)
    for _ in range(cfg.n_substeps):
        if robot.plant == "wip":
            data.ctrl[idx.act_legs[0]] = ctl.height_force(data.qpos[idx.qpos_legs[0]],
                                                          data.qvel[idx.qvel_legs[0]])
        mujoco.mj_step(model, data)


def _fell(robot, data, cfg, m, x_des: float) -> bool:
    """The env's fall rules, as ``run_trial`` checks them."""
    from hybrid_lmc_jax.evaluation.mujoco_engine import torso_top_z

    return bool(abs(m[1]) > cfg.fall_pitch or torso_top_z(robot, data) < cfg.fall_height
                or abs(x_des - m[0]) > cfg.max_position_error
                or not np.all(np.isfinite(data.qpos)))


def trial_draws(cfg, seed: int, n_steps: int):
    """What the evaluation of ``seed`` draws for its trial 0 (``mujoco_engine.trial_draws``)."""
    from hybrid_lmc_jax.evaluation import mujoco_engine as E

    env = E.env_for(cfg)
    return E.trial_draws(env, E.trial_keys(seed, 1), n_steps, env.task_index)


# ----------------------------------------------------------------------------- frames


@functools.lru_cache(maxsize=4)
def render_model(xml: str, width: int, height: int) -> mujoco.MjModel:
    """The robot's MJCF with a grid on the floor, a sky, a directional light and an
    offscreen buffer of the frame's size (visuals only: the qpos layout is the simulated
    model's)."""
    spec = mujoco.MjSpec.from_string(xml)
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT, mark=mujoco.mjtMark.mjMARK_EDGE,
                     width=64, height=64, rgb1=[0.8, 0.81, 0.83], markrgb=[0.6, 0.62, 0.66])
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=64, height=64,
                     rgb1=[0.55, 0.7, 0.85], rgb2=[0.95, 0.97, 1.0])
    mat = spec.add_material(name="grid", texrepeat=[4, 4], texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    floor = spec.geom("floor")
    floor.material, floor.rgba = "grid", [1, 1, 1, 1]
    for light in spec.lights:  # the MJCF's spot lights only the floor near the origin
        light.type, light.dir = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, [0.3, 0.5, -1.0]
    spec.visual.global_.offwidth, spec.visual.global_.offheight = width, height
    spec.visual.quality.offsamples = 0  # llvmpipe: multisampling triples the frame time
    return spec.compile()


class Renderer:
    """Offscreen frames of one robot model: :meth:`frame` (qpos, x_des, caption) -> RGB."""

    def __init__(self, robot, width: int, height: int):
        self.robot, self.size = robot, (width, height)
        self.model = render_model(robot.xml, width, height)
        self.data = mujoco.MjData(self.model)
        self.gl = gl_backend()[1](width, height)
        self.gl.make_current()
        self.con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scene = mujoco.MjvScene(self.model, maxgeom=200)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0  # 2x faster without a GPU
        self.opt, self.cam = mujoco.MjvOption(), mujoco.MjvCamera()
        self.cam.distance, self.cam.azimuth, self.cam.elevation = 1.5, 75.0, -8.0
        self.rect = mujoco.MjrRect(0, 0, width, height)

    def frame(self, qpos: np.ndarray, marker: tuple[np.ndarray, float],
              caption: tuple[str, str]) -> np.ndarray:
        """(height, width, 3) uint8: the robot at ``qpos``, the camera on its axle, the
        x_des ``marker`` (world xy, heading) and the two-column ``caption`` bottom left."""
        self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)
        self.cam.lookat[:] = (qpos[0], qpos[1], 0.36)
        mujoco.mjv_updateScene(self.model, self.data, self.opt, None, self.cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        self._marker(*marker)
        mujoco.mjr_render(self.rect, self.scene, self.con)
        mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT,
                           self.rect, caption[0], caption[1], self.con)
        rgb = np.empty((self.size[1], self.size[0], 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, self.rect, self.con)
        return rgb[::-1]

    def _marker(self, xy, yaw: float) -> None:
        """x_des: a green stripe across the path and a pole beside it, behind the robot."""
        c, sn = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]]).ravel()
        green = np.array([0.1, 0.7, 0.2, 0.8], np.float32)
        side = np.array([-sn, c]) * 0.28
        self._geom(mujoco.mjtGeom.mjGEOM_BOX, [0.01, 0.3, 0.001], [xy[0], xy[1], 0.001], rot,
                   green)
        self._geom(mujoco.mjtGeom.mjGEOM_CYLINDER, [0.012, 0.45, 0.0],
                   [xy[0] + side[0], xy[1] + side[1], 0.45], rot, green)

    def _geom(self, kind, size, pos, mat, rgba) -> None:
        s = self.scene
        if s.ngeom < s.maxgeom:
            g = s.geoms[s.ngeom]
            mujoco.mjv_initGeom(g, kind, np.asarray(size, np.float64),
                                np.asarray(pos, np.float64), mat, rgba)
            g.emission = 0.6
            s.ngeom += 1

    def close(self) -> None:
        self.con.free()
        self.gl.free()


def marker(tr: Trace, i: int) -> tuple[np.ndarray, float]:
    """(world xy, heading) of x_des at tick i: the axle moved by x_des - x along the
    heading."""
    heading = np.array([np.cos(tr.yaw[i]), np.sin(tr.yaw[i])])
    return tr.qpos[i, :2] + (tr.x_des[i] - tr.x[i]) * heading, float(tr.yaw[i])


def caption(tr: Trace, k: int) -> tuple[str, str]:
    """The caption at tick k: the controller, the time, x_des - x (held after a fall)."""
    i = min(k, len(tr.x) - 1)
    fell = f" (fell at {i * tr.control_dt:.2f} s)" if tr.fell and k >= i else ""
    return ("controller\ntime\nx_des - x",
            f"{tr.label}{fell}\n{k * tr.control_dt:5.2f} s\n{tr.x_des[i] - tr.x[i]:+.3f} m")


def frames(traces: Sequence[Trace], renderer: Renderer, n_steps: int, fps: int
           ) -> Iterator[np.ndarray]:
    """The clip's frames, the panels side by side, one every ``1 / fps`` s of the trial
    (to the nearest tick); a fallen trace holds its last pose."""
    every = max(1, round(1.0 / (fps * traces[0].control_dt)))
    for k in range(0, n_steps + 1, every):
        panels = []
        for tr in traces:
            i = min(k, len(tr.x) - 1)
            panels.append(renderer.frame(tr.qpos[i], marker(tr, i), caption(tr, k)))
        yield np.concatenate(panels, axis=1)


def frame_ms(control_dt: float, fps: int) -> int:
    """Milliseconds per frame: the ticks per frame in real time."""
    return int(round(1000.0 * max(1, round(1.0 / (fps * control_dt))) * control_dt))


# ----------------------------------------------------------------------------- writers


def write_gif(path: str, images: Iterable[np.ndarray], ms: int) -> int:
    """An atomic, looping GIF of ``images`` (one palette, from the first); the frame count
    given (Pillow stores a frame equal to the one before it as a longer duration of that
    one; the caption's clock makes every frame of a clip differ)."""
    from PIL import Image

    from hybrid_lmc_jax.fileio import atomic_writer

    it = iter(images)
    first = Image.fromarray(next(it)).quantize(96, dither=Image.Dither.NONE)
    count = [1]

    def rest():
        for a in it:
            count[0] += 1
            yield Image.fromarray(a).quantize(palette=first, dither=Image.Dither.NONE)

    with atomic_writer(path) as f:
        first.save(f, format="GIF", save_all=True, append_images=rest(), duration=ms, loop=0)
    return count[0]


def write_mp4(path: str, images: Iterable[np.ndarray], ms: int) -> int:
    """An atomic H.264 MP4 of ``images`` (PyAV); frame count."""
    from fractions import Fraction

    import av

    from hybrid_lmc_jax.fileio import atomic_writer

    n = 0
    with atomic_writer(path) as f, av.open(f, "w", format="mp4") as out:
        stream = None
        for a in images:
            if stream is None:
                stream = out.add_stream("h264", rate=Fraction(1000, ms))
                stream.height, stream.width = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
                stream.pix_fmt = "yuv420p"
            crop = np.ascontiguousarray(a[:stream.height, :stream.width])
            out.mux(stream.encode(av.VideoFrame.from_ndarray(crop, format="rgb24")))
            n += 1
        out.mux(stream.encode())
    return n


# ----------------------------------------------------------------------------- clips


@dataclasses.dataclass(frozen=True)
class Clip:
    path: str
    frames: int
    fps: float
    width: int
    height: int
    fell: tuple[bool, ...]

    def line(self) -> str:
        return (f"wrote {self.path} ({self.frames} frames, {self.width}x{self.height}, "
                f"{self.fps:g} fps; trial 0 in MuJoCo's C engine)")


def render_clip(path: str, panels: Sequence[tuple[str, object, dict]], params, seed: int = 0,
                gains=None, size=SIZE, fps: int = FPS) -> Clip:
    """Write the clip of trial 0 of ``seed``: one panel per (label, env config, policy-file
    entries) of ``panels``, left to right, on physical case ``params``; gains: the LQR
    gain K (4,) or None (each config's). The first panel's config draws the trial."""
    ext = video_format(path)
    (w, h), fps = check_size(size, fps)
    from hybrid_lmc_jax.evaluation.mujoco_engine import case_gains, env_for

    cfg0 = panels[0][1]
    robot = env_for(cfg0).robot
    n_steps = env_for(cfg0).episode_steps
    draws = trial_draws(cfg0, seed, n_steps)
    traces = [record_trace(label, robot, cfg, raw, params, draws, n_steps,
                           case_gains(cfg, gains, 1)[0].astype(np.float64))
              for label, cfg, raw in panels]
    renderer = Renderer(robot, w, h)
    try:
        ms = frame_ms(cfg0.control_dt, fps)
        write = write_gif if ext == ".gif" else write_mp4
        n = write(path, frames(traces, renderer, n_steps, fps), ms)
    finally:
        renderer.close()
    return Clip(os.fspath(path), n, 1000.0 / ms, w * len(panels), h,
                tuple(t.fell for t in traces))


def eval_clip(path: str, label: str, cfg, raw: dict | None, params, seed: int = 0,
              gains=None, compare: str | None = None, ensemble_only: bool = False,
              size=SIZE, fps: int = FPS) -> Clip:
    """``hlmc eval --video``: the clip of one controller (``raw``: its policy-file
    entries; None: the LQR of ``cfg``), with ``compare="lqr"`` the LQR beside it."""
    from hybrid_lmc_jax.evaluation.mujoco_engine import controller_raw, lqr_raw

    raw = lqr_raw(cfg) if raw is None else raw
    if ensemble_only:
        raw = controller_raw(raw, ensemble_only=True)
    panels = [(label, cfg, raw)]
    if compare == "lqr":
        lcfg = dataclasses.replace(cfg, lqr_in_loop=True)
        panels.append(("lqr", lcfg, lqr_raw(lcfg)))
    return render_clip(path, panels, params, seed, gains, size, fps)


def policy_clip(policy: str, path: str, seed: int = 0, size=SIZE, fps: int = FPS) -> Clip:
    """The clip of an exported policy file against the LQR (``hlmc train``'s DIR/clip.gif):
    trial 0 of ``seed`` on the file's own task and physical case (the plant's nominal one
    for a randomized training)."""
    from hybrid_lmc_jax.evaluation.evaluate import exported_setup
    from hybrid_lmc_jax.export import load_policy
    from hybrid_lmc_jax.robot import nominal

    lp = load_policy(policy)
    cfg, _, _, spec = exported_setup(lp, tasks=())
    own = lp.env_config
    params = own.physical if own.randomize is None else nominal(own.plant)
    compare = None if spec.method.name == "lqr" else "lqr"
    return eval_clip(path, spec.method.name, cfg, lp.raw, params, seed, None, compare,
                     size=size, fps=fps)
