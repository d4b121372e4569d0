"""Run an exported Hybrid LMC policy on a robot computer: numpy and the standard library only.

Copy this one file and the policy ``.npz`` (written by ``hybrid_lmc_jax.export``) onto the
robot, then at every control tick (``control_dt``, 10 ms by default)::

    ctl = Controller.load("policy.npz")
    tau_left, tau_right = ctl.step(x, pitch, xdot, pitchdot, yaw, yawdot,
                                   x_des=..., xdot_des=..., yaw_des=..., yawdot_des=...)

and the height servo: on the multi-body robot (``ctl.plant == "satyrr"``) the knee and hip
joint targets ``ctl.leg_targets(height_des)`` (rad, for the joint servos); on the ``wip``
plant, at the physics/servo rate, the torso slide force ``ctl.height_force(h, hdot)``.
``x`` is the traversed distance from the wheel encoders, r (mean wheel angle + the shin's
pitch), the shin's pitch being the IMU's less the knee and hip encoders on ``satyrr``;
``pitch`` is the torso IMU's.
``python deploy.py policy.npz --selftest`` (or ``pretrained`` for the policy shipped in the
package's ``assets/``) recomputes the golden vectors that JAX stored in
the file with this numpy code and fails (exit 1) if any differs by more than 1e-5.

What one tick computes (the training env's ``SatyrrEnv.step`` exactly):

    tau_LQR = r * (-K (q - q_des)),  q = [x, theta, xdot, thetadot], q_des = [x_des, 0, xdot_des, 0]
    s       = q | tau_LQR, tau_phi, tau_c of the previous tick | x_des, 0 |
              x_des - x at ticks k-2, k-1, k | xdot at ticks k-2, k-1, k     (15, then masked)
    a       = the method's action in [-1, 1] on (s - mean) / std:
                direct SAC: tanh(mu) (or a tanh sample); DDPG: the actor's output;
                fused (BCF, Hybrid LMC): eqs. (4)-(5) over the members, eq. (3) with
                N(tau_LQR / prior_scale, sigma_H^2) (prior_scale: action_scale in files
                without it), tanh(mu_phi) (or tanh of a sample);
                ensemble_only: tanh(mu_Pi); LQR: 0
    tau_phi = action_scale * a;   tau_c = tau_LQR + tau_phi (lqr_in_loop, eq. (2)) or tau_phi
    tau_psi = kp_yaw wrap(yaw_des - yaw) + kd_yaw (yawdot_des - yawdot)
    left, right = tau_c / 2 - tau_psi, tau_c / 2 + tau_psi, each clipped to +-wheel_torque_limit

On the first tick after ``load`` / ``reset`` the previous torques are zero and the error and
velocity histories are filled with the current values, as at an env reset. Torques are
wheel-shaft torques in N m (the simulator's gear scale of the physical case is the
robot's own business). Arithmetic is float64.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import zipfile

import numpy as np

FORMAT = "hybrid_lmc_jax.policy/1"
OBS_NAMES = (
    "x", "theta", "xdot", "thetadot",
    "tau_lqr_prev", "tau_phi_prev", "tau_c_prev",
    "x_des", "theta_des",
    "x_err_tm2", "x_err_tm1", "x_err_t",
    "xdot_tm2", "xdot_tm1", "xdot_t",
)
"""The 15 entries of the full observation, in order (hybrid_lmc_jax.envs.observation)."""
VAR_EPS = 1e-12
"""Floor on the mixture variance of eq. (5) (hybrid_lmc_jax.agents.fusion.VAR_EPS)."""
SELFTEST_TOL = 1e-5
REQUIRED_KEYS = (
    "format", "version", "method", "fusion", "learner", "lqr_in_loop", "members",
    "actor_kind", "act_dim", "hidden", "log_std_min", "log_std_max", "obs_names",
    "obs_mask_name", "obs_index", "obs_mean", "obs_std", "action_scale", "sigma_h2",
    "ensemble_only", "lqr_K", "pd_gains", "torso_mass_ff", "gravity", "wheel_radius",
    "wheel_torque_limit", "height_force_limit", "control_dt", "physics_dt", "env_config",
    "train_config", "golden_obs", "golden_tau_lqr", "golden_action",
)
"""Keys every policy file has; the actor's layers ``actor/Dense_{i}/kernel|bias`` come on top."""
OPTIONAL_KEYS = ("plant", "leg_link_length", "hip_height", "prior_scale")
"""Keys of files exported since the multi-body plant (a file without them: the ``wip``
plant)."""
_FUSIONS = ("none", "direct", "fused")
_KINDS = ("none", "gaussian", "deterministic")
_ZIP_MAGIC = b"PK\x03\x04"


class PolicyFileError(ValueError):
    """A policy file that cannot be used; the message is one line naming the file."""


# ------------------------------------------------------------------------------ reading


def _fail(path, problem: str) -> PolicyFileError:
    return PolicyFileError(f"{path}: {problem}")


def read_npz(path) -> dict[str, np.ndarray]:
    """All entries of an ``.npz`` read eagerly with ``allow_pickle=False``.

    Raises :class:`PolicyFileError` (one line) for a missing file, a file that is not a zip
    archive, a truncated or corrupted one (CRC errors included) and one that needs pickle.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise _fail(path, "no such policy file")
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
        if magic != _ZIP_MAGIC:
            raise _fail(path, "not an npz (zip) archive")
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except PolicyFileError:
        raise
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise _fail(path, "needs pickle (object arrays); a policy file never does") from None
        raise _fail(path, f"corrupted npz ({_one_line(e)})") from None
    except (zipfile.BadZipFile, OSError, EOFError, KeyError) as e:
        raise _fail(path, f"truncated or corrupted npz ({_one_line(e)})") from None


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text[:200]


def _str(raw, key) -> str:
    return str(raw[key].item()) if raw[key].ndim == 0 else str(raw[key])


def layer_names(raw: dict) -> list[int]:
    """Indices i of the ``actor/Dense_{i}`` layers present, sorted."""
    idx = set()
    for k in raw:
        if k.startswith("actor/Dense_") and k.endswith(("/kernel", "/bias")):
            idx.add(int(k.split("/")[1][len("Dense_"):]))
    return sorted(idx)


def validate(raw: dict, path) -> None:
    """Check a policy file's format, keys and shapes; one-line PolicyFileError if not."""
    try:
        _validate(raw, path)
    except PolicyFileError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as e:
        raise _fail(path, f"malformed policy entry ({_one_line(e)})") from None


def _validate(raw: dict, path) -> None:
    if "format" not in raw:
        raise _fail(path, "not a hybrid_lmc_jax policy file (no 'format' entry)")
    if _str(raw, "format") != FORMAT:
        raise _fail(path, f"format {_str(raw, 'format')!r} is not {FORMAT!r}")
    for k in REQUIRED_KEYS:
        if k not in raw:
            raise _fail(path, f"missing key {k!r}")
    if tuple(json.loads(_str(raw, "obs_names"))) != OBS_NAMES:
        raise _fail(path, "observation names differ from this controller's 15-entry layout")
    if _str(raw, "fusion") not in _FUSIONS or _str(raw, "actor_kind") not in _KINDS:
        raise _fail(path, f"unknown fusion {_str(raw, 'fusion')!r} or actor kind "
                          f"{_str(raw, 'actor_kind')!r}")
    _validate_obs(raw, path)
    _validate_layers(raw, path)
    _validate_golden(raw, path)


def _validate_obs(raw, path) -> None:
    idx = raw["obs_index"]
    n = idx.shape[0] if idx.ndim == 1 else 0
    ok = n >= 1 and idx.dtype.kind in "iu" and len(set(idx.tolist())) == n
    if not (ok and 0 <= idx.min() and idx.max() < len(OBS_NAMES)):
        raise _fail(path, f"obs_index {idx.tolist()} is not a set of indices into 15 entries")
    for k in ("obs_mean", "obs_std"):
        if raw[k].shape != (n,):
            raise _fail(path, f"{k} has shape {raw[k].shape}, expected ({n},)")
    if not np.all(raw["obs_std"] > 0):
        raise _fail(path, "obs_std must be positive")
    if raw["lqr_K"].shape != (4,) or raw["pd_gains"].shape != (4,):
        raise _fail(path, "lqr_K and pd_gains must have 4 entries each")


def _validate_layers(raw, path) -> None:
    kind, layers = _str(raw, "actor_kind"), layer_names(raw)
    members = int(raw["members"])
    if kind == "none":
        if layers:
            raise _fail(path, "actor layers present for a method without an actor")
        return
    hidden = [int(h) for h in raw["hidden"]]
    if layers != list(range(len(hidden) + 1)):
        raise _fail(path, f"actor layers Dense_{layers} do not match hidden {hidden}")
    act_dim = int(raw["act_dim"])
    dims = [raw["obs_index"].shape[0], *hidden, act_dim * (2 if kind == "gaussian" else 1)]
    for i in layers:
        for part, shape in (("kernel", (members, dims[i], dims[i + 1])),
                            ("bias", (members, dims[i + 1]))):
            key = f"actor/Dense_{i}/{part}"
            if key not in raw:
                raise _fail(path, f"missing key {key!r}")
            got = raw[key].shape
            if got[:1] != (members,):
                raise _fail(path, f"member axes inconsistent: {key} has {got[0] if got else 0} "
                                  f"members, 'members' says {members}")
            if got != shape:
                raise _fail(path, f"{key} has shape {got}, expected {shape}")


def _validate_golden(raw, path) -> None:
    g, n = raw["golden_obs"], raw["obs_index"].shape[0]
    if g.ndim != 2 or g.shape[1] != n:
        raise _fail(path, f"golden_obs has shape {g.shape}, expected (G, {n})")
    act = (g.shape[0], int(raw["act_dim"]))
    if raw["golden_tau_lqr"].shape != (g.shape[0],) or raw["golden_action"].shape != act:
        raise _fail(path, "golden_tau_lqr / golden_action shapes do not match golden_obs")


PRETRAINED = "pretrained"  # the policy name that means the shipped pretrained Hybrid LMC


def pretrained_path() -> str:
    """The shipped pretrained Hybrid LMC: ``assets/pretrained_hybrid_lmc.npz`` beside this
    file (in the package, or beside a copied deploy.py); it may be absent."""
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.join(here, "assets", "pretrained_hybrid_lmc.npz")


def prior_scale_of(raw: dict) -> float:
    """u of eq. (3)'s prior mean mu_H = tau_LQR / u (N m); files without ``prior_scale``
    (exported before it existed) were trained with u = action_scale."""
    return float(raw["prior_scale"] if "prior_scale" in raw else raw["action_scale"])


def read_policy(path) -> dict[str, np.ndarray]:
    """Read and validate a policy file (numpy only); see :func:`read_npz`, :func:`validate`."""
    raw = read_npz(path)
    validate(raw, os.fspath(path))
    return raw


# ------------------------------------------------------------------------------ networks


def mlp(x: np.ndarray, kernels: list[np.ndarray], biases: list[np.ndarray]) -> np.ndarray:
    """Stacked relu MLP: x (in,) -> (M, out); kernels (M, in, out), biases (M, out).

    y = relu(x W_i + b_i) for the hidden layers, linear last layer (flax ``Dense_i``).
    """
    h = np.broadcast_to(x, (kernels[0].shape[0], x.shape[-1]))
    for i, (w, b) in enumerate(zip(kernels, biases, strict=True)):
        h = np.einsum("mi,mio->mo", h, w) + b
        if i < len(kernels) - 1:
            h = np.maximum(h, 0.0)
    return h


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi) (hybrid_lmc_jax.control.pd.wrap_angle)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def mixture_moments(mu_m: np.ndarray, var_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (4)-(5): mean and variance of the uniform mixture of the M members (M, act_dim).

    var_Pi = mean(var_m) + mean((mu_m - mu_Pi)^2), the law-of-total-variance form of eq. (5).
    """
    mu_pi = mu_m.mean(axis=0)
    var_pi = var_m.mean(axis=0) + np.square(mu_m - mu_pi).mean(axis=0)
    return mu_pi, np.maximum(var_pi, VAR_EPS)


def product_with_prior(mu_pi, var_pi, mu_h, var_h) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (3): phi = Pi x N(mu_H, var_H), normalized."""
    total = var_pi + var_h
    return (mu_pi * var_h + mu_h * var_pi) / total, var_h * var_pi / total


# ------------------------------------------------------------------------------ controller


class Controller:
    """The exported controller: LQR + learned torque + yaw PD, one call per control tick."""

    def __init__(self, raw: dict, rng_seed=None, deterministic: bool = True, path="<policy>"):
        validate(raw, path)
        self.raw, self.path, self.deterministic = raw, path, bool(deterministic)
        self.rng = np.random.default_rng(rng_seed)
        self.method, self.fusion = _str(raw, "method"), _str(raw, "fusion")
        self.kind = _str(raw, "actor_kind")
        self.lqr_in_loop, self.ensemble_only = bool(raw["lqr_in_loop"]), bool(raw["ensemble_only"])
        self.act_dim = int(raw["act_dim"])
        f = np.float64
        self.obs_index = raw["obs_index"].astype(np.int64)
        self.obs_mean, self.obs_std = raw["obs_mean"].astype(f), raw["obs_std"].astype(f)
        layers = layer_names(raw)
        self.kernels = [raw[f"actor/Dense_{i}/kernel"].astype(f) for i in layers]
        self.biases = [raw[f"actor/Dense_{i}/bias"].astype(f) for i in layers]
        self.log_std = (float(raw["log_std_min"]), float(raw["log_std_max"]))
        self.action_scale, self.sigma_h2 = float(raw["action_scale"]), float(raw["sigma_h2"])
        self.prior_scale = prior_scale_of(raw)
        self.K, self.r = raw["lqr_K"].astype(f), float(raw["wheel_radius"])
        self.kp_yaw, self.kd_yaw, self.kp_h, self.kd_h = (float(g) for g in raw["pd_gains"])
        self.weight_ff = float(raw["torso_mass_ff"]) * float(raw["gravity"])
        self.torque_limit = float(raw["wheel_torque_limit"])
        self.force_limit = float(raw["height_force_limit"])
        self.control_dt = float(raw["control_dt"])
        self.plant = _str(raw, "plant") if "plant" in raw else "wip"
        self.leg_link = float(raw["leg_link_length"]) if "leg_link_length" in raw else 0.15
        self.hip_height = float(raw["hip_height"]) if "hip_height" in raw else 0.26
        self.reset()

    @classmethod
    def load(cls, path, rng_seed=None, deterministic: bool = True) -> Controller:
        """Read ``path`` (``allow_pickle=False``), validate it, and build the controller."""
        return cls(read_npz(path), rng_seed, deterministic, os.fspath(path))

    def reset(self) -> None:
        """Forget the previous torques and the histories (the next tick is a first tick)."""
        self.prev_tau = np.zeros(3)
        self.x_err_hist: np.ndarray | None = None
        self.xdot_hist: np.ndarray | None = None
        self.last: dict = {}

    # -------------------------------------------------------------- the learned part
    def member_outputs(self, obs_norm: np.ndarray) -> np.ndarray:
        """Last-layer outputs of every member (M, out) on a normalized observation."""
        return mlp(obs_norm, self.kernels, self.biases)

    def _gaussians(self, obs_norm):
        out = self.member_outputs(obs_norm)
        mu, log_std = out[:, : self.act_dim], out[:, self.act_dim:]
        return mu, np.clip(log_std, *self.log_std)

    def _tanh_sample(self, mu, std) -> np.ndarray:
        if self.deterministic:
            return np.tanh(mu)
        return np.tanh(mu + std * self.rng.standard_normal(mu.shape))

    def action(self, obs: np.ndarray, tau_lqr: float) -> np.ndarray:
        """The method's action a (act_dim,) in [-1, 1] for a masked, unnormalized obs."""
        if self.fusion == "none":
            return np.zeros(self.act_dim)
        x = (np.asarray(obs, np.float64) - self.obs_mean) / self.obs_std
        if self.kind == "deterministic":  # DDPG: the actor's output (no exploration noise)
            return np.tanh(self.member_outputs(x)[0])
        mu, log_std = self._gaussians(x)
        if self.fusion == "direct":
            return self._tanh_sample(mu[0], np.exp(log_std[0]))
        mu_pi, var_pi = mixture_moments(mu, np.exp(2.0 * log_std))  # eqs. (4)-(5)
        if self.ensemble_only:
            return np.tanh(mu_pi)
        mu_h = np.full(self.act_dim, tau_lqr / self.prior_scale)
        mu_phi, var_phi = product_with_prior(mu_pi, var_pi, mu_h, self.sigma_h2)  # eq. (3)
        return self._tanh_sample(mu_phi, np.sqrt(var_phi))

    # -------------------------------------------------------------- one tick
    def lqr_torque(self, x, pitch, xdot, pitchdot, x_des=0.0, xdot_des=0.0) -> float:
        """tau_LQR = r * (-K (q - q_des)), the LQR's total wheel torque (N m)."""
        e = np.array([x - x_des, pitch, xdot - xdot_des, pitchdot])
        return self.r * float(-(self.K @ e))

    def observe(self, x, pitch, xdot, pitchdot, x_des) -> np.ndarray:
        """Update the histories with this tick's values and return the 15-entry s."""
        ex = x_des - x
        if self.x_err_hist is None:
            self.x_err_hist, self.xdot_hist = np.full(3, ex), np.full(3, float(xdot))
        else:
            self.x_err_hist = np.append(self.x_err_hist[1:], ex)
            self.xdot_hist = np.append(self.xdot_hist[1:], xdot)
        return np.concatenate([[x, pitch, xdot, pitchdot], self.prev_tau, [x_des, 0.0],
                               self.x_err_hist, self.xdot_hist])

    def step(self, x, pitch, xdot, pitchdot, yaw=0.0, yawdot=0.0, x_des=0.0, xdot_des=0.0,
             yaw_des=0.0, yawdot_des=0.0) -> tuple[float, float]:
        """One control tick: measurements and commands (SI units) -> (tau_left, tau_right) N m.

        Raises ValueError on a non-finite input (a sensor fault must not become a torque).
        """
        args = dict(x=x, pitch=pitch, xdot=xdot, pitchdot=pitchdot, yaw=yaw, yawdot=yawdot,
                    x_des=x_des, xdot_des=xdot_des, yaw_des=yaw_des, yawdot_des=yawdot_des)
        v = {k: float(a) for k, a in args.items()}
        bad = [k for k, a in v.items() if not math.isfinite(a)]
        if bad:
            raise ValueError(f"non-finite input(s) {', '.join(bad)}: no torque computed")
        tau_lqr = self.lqr_torque(v["x"], v["pitch"], v["xdot"], v["pitchdot"], v["x_des"],
                                  v["xdot_des"])
        s = self.observe(v["x"], v["pitch"], v["xdot"], v["pitchdot"], v["x_des"])
        obs = s[self.obs_index]
        a = self.action(obs, tau_lqr)
        tau_phi = self.action_scale * float(np.clip(a[0], -1.0, 1.0))
        tau_c = (tau_lqr if self.lqr_in_loop else 0.0) + tau_phi  # eq. (2)
        tau_psi = self.kp_yaw * wrap_angle(v["yaw_des"] - v["yaw"]) + \
            self.kd_yaw * (v["yawdot_des"] - v["yawdot"])
        left, right = 0.5 * tau_c - tau_psi, 0.5 * tau_c + tau_psi
        self.prev_tau = np.array([tau_lqr, tau_phi, tau_c])
        lim = self.torque_limit
        left, right = min(max(left, -lim), lim), min(max(right, -lim), lim)
        self.last = dict(tau_lqr=tau_lqr, tau_phi=tau_phi, tau_c=tau_c, tau_psi=tau_psi,
                         action=a, obs=obs, left=left, right=right)
        return left, right

    def leg_targets(self, height_des=0.0) -> tuple[float, float]:
        """The ``satyrr`` plant's (knee, hip) joint targets (rad) that put the hip
        ``height_des`` m above its nominal height with the torso on the axle-hip line:
        each link of length L makes beta = acos((h + height_des) / (2 L)) with that line,
        and with delta = beta0 - beta the knee goes to 2 delta and the hip to -delta."""
        if self.plant != "satyrr":
            raise ValueError(f"leg_targets is the satyrr plant's servo; this file's plant is "
                             f"{self.plant} (use height_force)")
        two_l = 2.0 * self.leg_link
        beta0 = math.acos(self.hip_height / two_l)
        ratio = min(max((self.hip_height + float(height_des)) / two_l, -1.0), 1.0)
        delta = beta0 - math.acos(ratio)
        return 2.0 * delta, -delta

    def height_force(self, height, heightdot, height_des=0.0) -> float:
        """The ``wip`` plant's torso slide force (N): kp (h_des - h) - kd hdot + m_torso g,
        clipped; run it at the servo (physics) rate, as the simulator does."""
        f = self.kp_h * (height_des - height) - self.kd_h * heightdot + self.weight_ff
        return min(max(float(f), -self.force_limit), self.force_limit)


# ------------------------------------------------------------------------------ command line


def selftest(ctl: Controller) -> tuple[int, float]:
    """(number of golden vectors, max |numpy action - JAX golden_action|), deterministic."""
    ctl = Controller(ctl.raw, deterministic=True, path=ctl.path)
    raw = ctl.raw
    got = np.array([ctl.action(o, float(t))
                    for o, t in zip(raw["golden_obs"], raw["golden_tau_lqr"], strict=True)])
    diff = np.abs(got.reshape(raw["golden_action"].shape) - raw["golden_action"])
    return len(got), float(np.max(diff)) if diff.size else 0.0


def _summary(ctl: Controller) -> str:
    r = ctl.raw
    return (f"{ctl.path}: method {ctl.method} ({_str(r, 'fusion')}, "
            f"{int(r['members'])} member(s), LQR in loop: {ctl.lqr_in_loop}), observation "
            f"{_str(r, 'obs_mask_name')} ({ctl.obs_index.size} entries), action_scale "
            f"{ctl.action_scale:g} N m, control_dt {ctl.control_dt:g} s, exported by "
            f"hybrid_lmc_jax {_str(r, 'version')}")


def main(argv=None) -> int:
    """``deploy.py POLICY.npz [--selftest]``: 0 ok, 1 selftest mismatch, 2 unusable file."""
    ap = argparse.ArgumentParser(prog="deploy.py", description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="policy .npz written by hybrid_lmc_jax.export, or "
                    f"'{PRETRAINED}' (the shipped one: {pretrained_path()})")
    ap.add_argument("--selftest", action="store_true",
                    help="recompute the stored golden actions with numpy (tolerance 1e-5)")
    args = ap.parse_args(argv)
    try:
        path = pretrained_path() if args.policy == PRETRAINED else args.policy
        ctl = Controller.load(path)
    except PolicyFileError as e:
        print(f"deploy.py: error: {e}", file=sys.stderr)
        return 2
    if not args.selftest:
        print(_summary(ctl))
        return 0
    n, worst = selftest(ctl)
    if not worst <= SELFTEST_TOL:  # also catches NaN
        print(f"selftest FAILED: max |diff| = {worst:.3g} > {SELFTEST_TOL:g} over {n} golden "
              f"vectors")
        return 1
    print(f"selftest OK: {n} golden vectors, max |diff| = {worst:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
