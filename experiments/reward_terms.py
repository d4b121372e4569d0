"""Diagnostic: where eq. (6)'s reward comes from, per controller.

Eq. (6) (hybrid_lmc_jax/envs/reward.py) is the sum of three terms per 100 Hz tick:

    tracking  -|| diag(K) e ||_2,                  K = [0.1, 0.1]
    in_band   1(|err x| < 1) 1(|err theta| < 0.35)
    improving 1(|err x| < |err' x|) 1(|err theta| < |err' theta|)

This script rolls out the LQR alone and any exported policies (``--policy NPZ ...``) on
one task and case, and hand-made residuals on top of them: ``--bias B ...`` adds the
constant tau_phi = B (action units) to the LQR and to every policy, ``--noise A ...`` adds
to the LQR (alone and with each bias) a residual drawn uniformly from [-A, A] at every
tick (independent of the state: it can only be rewarded through the indicators). It records every tick, reads the three terms from the env's metrics
(``reward_tracking``, ``reward_in_band``, ``reward_improving``; a trajectory without them
has them recomputed, ticks 1..T-1), checks their sum against the env's own reward, and
reports per controller: the mean
of each term per tick, the fraction of ticks on which ``improving`` fires, the episode
return and the position RMSE. It answers whether a higher return means better tracking
under eq. (6), or whether return is earned by the indicators. Every controller is scored
with the paper's K = [0.1, 0.1], also a policy trained with another ``--reward-k``.

    python experiments/reward_terms.py --policy runs/x/policy.npz [--task velocity]
        [--case case1] [--trials 5] [--bias 0.7] [--noise 0.25 0.5]
        [--out-dir experiments/results]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TERMS = ("tracking", "in_band", "improving")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", nargs="*", default=[], metavar="NPZ",
                   help="exported policies to compare with the LQR ('pretrained' allowed)")
    p.add_argument("--task", default="velocity", help="task (default velocity)")
    p.add_argument("--case", default="case1", help="physical case (default case1)")
    p.add_argument("--trials", type=int, default=5, help="trials per controller (default 5)")
    p.add_argument("--bias", nargs="*", type=float, default=[], metavar="B",
                   help="constant residuals added to the LQR and to every policy (action units)")
    p.add_argument("--noise", nargs="*", type=float, default=[], metavar="A",
                   help="amplitudes of uniform per-tick residuals U(-A, A) added to the LQR, "
                   "alone and with each --bias")
    p.add_argument("--out-dir", default=os.path.join(ROOT, "experiments", "results"),
                   help="where reward_terms.md / .json go")
    return p.parse_args(argv)


def terms_of(traj: dict, alive: np.ndarray) -> dict:
    """Mean per tick of the three terms of eq. (6), from recorded trajectories (trials, T).

    The env's own terms (its metrics ``reward_<term>``) on every tick that counts
    (``alive``); a trajectory without them has them recomputed on ticks 1..T-1 (tick 0's
    err' needs the reset state, which the trajectory does not hold). Also returns the
    largest difference between the terms' sum and the env's reward on those ticks and
    ``terms_from`` ("env" or "recomputed")."""
    env_terms = all(f"reward_{k}" in traj for k in TERMS)
    first = 0 if env_terms else 1
    per_tick = ({k: np.asarray(traj[f"reward_{k}"], np.float64) for k in TERMS} if env_terms
                else _recomputed(traj))
    mask = alive[:, first:]
    n = max(int(mask.sum()), 1)
    out = {k: float((v * mask).sum() / n) for k, v in per_tick.items()}
    diff = (sum(per_tick.values()) - np.asarray(traj["reward"], np.float64)[:, first:])[mask]
    out["max_abs_diff_to_env_reward"] = float(np.max(np.abs(diff), initial=0.0))
    out["terms_from"] = "env" if env_terms else "recomputed"
    out["return_per_trial"] = float((np.asarray(traj["reward"]) * alive).sum() / len(alive))
    return out


def _recomputed(traj: dict) -> dict:
    """The three terms on ticks 1..T-1, recomputed from x, theta and x_des."""
    from hybrid_lmc_jax.envs.reward import PITCH_BAND, POSITION_BAND, REWARD_K

    x, th, xd = (np.asarray(traj[k], np.float64) for k in ("x", "theta", "x_des"))
    ex, eth = (xd - x)[:, 1:], -th[:, 1:]
    ex_p, eth_p = (xd[:, 1:] - x[:, :-1]), -th[:, :-1]
    return {
        "tracking": -np.sqrt((REWARD_K[0] * ex) ** 2 + (REWARD_K[1] * eth) ** 2),
        "in_band": ((np.abs(ex) < POSITION_BAND) & (np.abs(eth) < PITCH_BAND)).astype(float),
        "improving": ((np.abs(ex) < np.abs(ex_p)) & (np.abs(eth) < np.abs(eth_p))).astype(float),
    }


@functools.cache
def with_residual(apply):
    """``apply`` plus a hand-made residual: params ``(inner, b, a)`` give
    apply(inner, ...) + b + a u, u ~ U(-1, 1) drawn afresh every tick (from the tick's key
    folded, so ``apply`` sees its own key unchanged). One function per ``apply``: every
    (b, a) runs the same compiled rollout."""
    import jax

    def fn(params, obs, tau_lqr, key):
        inner, b, a = params
        u = jax.random.uniform(jax.random.fold_in(key, 7), (1,), minval=-1.0, maxval=1.0)
        return apply(inner, obs, tau_lqr, key) + b + a * u

    return fn


def _plus(name: str, setup: tuple, b: float = 0.0, a: float = 0.0) -> tuple[str, tuple]:
    cfg, apply, params = setup
    label = name + (f" + b = {b:+.2f}" if b else "") + (f" + U(-{a:g}, {a:g})" if a else "")
    return label, (cfg, with_residual(apply), (params, np.float32(b), np.float32(a)))


def controllers(args) -> list[tuple[str, tuple]]:
    from hybrid_lmc_jax.envs.reward import REWARD_K
    from hybrid_lmc_jax.evaluation.evaluate import exported_setup, lqr_setup
    from hybrid_lmc_jax.export import load_policy, pretrained_path

    lqr = lqr_setup(task=args.task, reward_k=REWARD_K)
    out = [("LQR", lqr)] + [_plus("LQR", lqr, b=b) for b in args.bias]
    out += [_plus("LQR", lqr, b=b, a=a) for b in [0.0, *args.bias] for a in args.noise]
    for path in args.policy:
        real = pretrained_path() if path == "pretrained" else path
        loaded = load_policy(real)
        # scored with the paper's eq. (6) whatever --reward-k the policy was trained with
        cfg, apply, params, spec = exported_setup(loaded, task=args.task, reward_k=REWARD_K)
        name = f"{spec.method.name} ({os.path.basename(real)})"
        out += [(name, (cfg, apply, params))] + [_plus(name, (cfg, apply, params), b=b)
                                                 for b in args.bias]
    return out


def measure(args) -> dict:
    from hybrid_lmc_jax.evaluation.evaluate import evaluate_policy
    from hybrid_lmc_jax.robot.params import get_case

    case = get_case(args.case)
    rows = {}
    for name, (cfg, apply, params) in controllers(args):
        res = evaluate_policy(cfg, apply, params, [case], trials=args.trials, record=True)
        traj = {k: np.asarray(v)[0] for k, v in res.traj.items()}
        row = terms_of(traj, res.alive_mask()[0])
        s = res.summary(0)
        row.update(position_rmse=s["rmse"]["position"], pitch_rmse=s["rmse"]["pitch"],
                   fell=s["fell"], lasted=s["lasted"])
        rows[name] = row
    return rows


def render(args, rows: dict, discussion: str = "(to be written)\n") -> str:
    head = ["controller", "tracking / tick", "in_band / tick", "improving / tick",
            "return / trial", "position RMSE (m)", "pitch RMSE (rad)", "fell"]
    import datetime

    import jax
    from common import git_commit

    from hybrid_lmc_jax.envs import EnvConfig

    dev = jax.devices()[0]
    lines = ["# Where eq. (6)'s reward comes from", "",
             f"- task: {args.task}, {args.case}, {args.trials} trials",
             f"- device: {dev.platform} ({getattr(dev, 'device_kind', '?')}), commit: "
             f"{git_commit()}, date: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC",
             "- policies: " + (", ".join(args.policy) or "none (LQR only)"),
             f"- hand-made residuals (action units, x {EnvConfig().action_scale:g} N m): biases "
             f"{args.bias or 'none'}, uniform noise amplitudes {args.noise or 'none'}",
             "- written by `experiments/reward_terms.py` (its docstring says how)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['tracking']:.4f} | {r['in_band']:.3f} | "
                     f"{r['improving']:.3f} | {r['return_per_trial']:.1f} | "
                     f"{r['position_rmse']:.3f} | {r['pitch_rmse']:.3f} | {r['fell']:g} |")
    diff = max(r["max_abs_diff_to_env_reward"] for r in rows.values())
    if all(r.get("terms_from") == "env" for r in rows.values()):
        check = (f"The terms are the env's own (its metrics reward_tracking, reward_in_band, "
                 f"reward_improving, every tick); their sum differs from the env's reward by "
                 f"at most {diff:.2g} per tick.")
    else:
        check = (f"The terms recomputed from the trajectories differ from the env's reward "
                 f"by at most {diff:.2g} per tick (ticks 1..T-1; tick 0 needs the reset "
                 f"state).")
    lines += ["", check, "",
              "## Discussion", "", discussion]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.trials < 1:
        print("reward_terms: --trials must be >= 1", file=sys.stderr)
        return 2
    if any(a < 0 for a in args.noise):
        print("reward_terms: --noise amplitudes must be >= 0", file=sys.stderr)
        return 2
    sys.path.insert(0, ROOT)
    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    try:
        rows = measure(args)
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"reward_terms: {e}", file=sys.stderr)
        return 2
    from common import keep_section

    md = os.path.join(args.out_dir, "reward_terms.md")
    js = os.path.join(args.out_dir, "reward_terms.json")
    text = render(args, rows, keep_section(md, "Discussion", "(to be written)\n"))
    try:
        os.makedirs(args.out_dir, exist_ok=True)
        for path, body in ((md, text), (js, json.dumps(rows, indent=2))):
            with open(path + ".tmp", "w", encoding="utf-8") as f:
                f.write(body)
            os.replace(path + ".tmp", path)
    except OSError as e:
        print(f"reward_terms: cannot write to --out-dir {args.out_dir}: {e}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
