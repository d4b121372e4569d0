"""What lets Hybrid LMC's ensemble take the correction (issue 25, item 2): each candidate
trained against the paper's settings, one change at a time, on Task 2 (velocity) case 1,
5 seeds, each run's best model evaluated on 50 trials of that cell beside the LQR on the
same trials.

A candidate is one reading of the paper or one choice it is silent on (CANDIDATES says
which); eq. (6) and sigma_H^2 = 0.4 stay as the paper gives them. The results file
accumulates: every invocation adds or replaces the candidates it ran (a candidate
already in the JSON is reported as it was unless ``--rerun``), so a table stopped by a
time limit keeps what finished.

    python experiments/learning_candidates.py --candidates baseline,fused_loss
    python experiments/learning_candidates.py --quick --candidates baseline
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from typing import NamedTuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402

from hybrid_lmc_jax.cliutil import UserError  # noqa: E402
from hybrid_lmc_jax.envs.reward import REWARD_K  # noqa: E402
from hybrid_lmc_jax.evaluation.plots import save_figure  # noqa: E402
from hybrid_lmc_jax.training import loop  # noqa: E402
from hybrid_lmc_jax.training.presets import preset  # noqa: E402

NAME = "learning_candidates"
TARGET = 0.6  # Hybrid LMC's position RMSE / the LQR's on Task 2 case 1 (issue 25's goal)
TRIALS = 50


class Candidate(NamedTuple):
    what: str  # the change, in words
    reading: str  # why it is within the paper: a reading of it, or a choice it leaves open
    change: object  # TrainConfig -> TrainConfig
    inside: bool = True  # False: a change of eq. (6) itself, measured but never a default


def _sac(**kw):
    return lambda cfg: dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, **kw))


def _paper_schedule(cfg):
    """The ``paper`` preset's replay ratio (1,000 gradient steps of batch 64 per 1,000 env
    steps of one env), same env steps, warm-up and evaluations (a chunk as many env steps
    as the baseline's, at least one iteration) as the baseline."""
    p = preset("paper")
    per_chunk = cfg.num_envs * cfg.collect_steps * cfg.iters_per_chunk
    return dataclasses.replace(cfg, num_envs=p.num_envs, collect_steps=p.collect_steps,
                               grad_steps=p.grad_steps, batch_size=p.batch_size,
                               iters_per_chunk=max(1, per_chunk // p.collect_steps))


def _replay_ratio(cfg) -> float:
    """Samples a member draws per collected transition: gradient steps x batch over the
    transitions an iteration collects."""
    return cfg.grad_steps * cfg.batch_size / (cfg.num_envs * cfg.collect_steps)


PAPER_REPLAY_RATIO = _replay_ratio(preset("paper"))
"""The ``paper`` preset's (1,000 gradient steps of batch 64 per 1,000 env steps): 64."""


def _paper_replay_ratio(cfg):
    """The paper's replay ratio (:data:`PAPER_REPLAY_RATIO`) in the preset's own shape (its
    envs, collection, batch and chunks): only the gradient steps per iteration change."""
    per_iter = cfg.num_envs * cfg.collect_steps
    return dataclasses.replace(cfg, grad_steps=max(
        1, round(PAPER_REPLAY_RATIO * per_iter / cfg.batch_size)))


CANDIDATES: dict[str, Candidate] = {
    "baseline": Candidate(
        "the `fast` preset (members' losses at their own samples, target entropy -1, alpha "
        "unbounded, reward scale 1) with eq. (3)'s prior mean in action units, mu_H = "
        "tau_LQR / 1 N m", "the project's defaults until prior_torque_units was adopted",
        lambda c: c),
    "paper_schedule": Candidate(
        "the `paper` preset's replay ratio: 1,000 gradient steps of batch 64 per 1,000 "
        "env steps of one env", "Training Details (Spinning Up's schedule)", _paper_schedule),
    "replay_ratio_64": Candidate(
        "the paper's replay ratio (each transition drawn 64 times a member: 1,000 gradient "
        "steps of batch 64 per 1,000 env steps) in the preset's shape: its envs, batch and "
        "collection, more gradient steps an iteration (128 instead of the fast preset's 16; "
        "16 instead of 8 in the CPU shape it had until 5df917f)",
        "Training Details (Spinning Up's schedule), with the updates interleaved with many "
        "envs' collection instead of in phases of 1,000",
        _paper_replay_ratio),
    "longer": Candidate(
        "3 x the env steps", "the paper trains 2e6 steps (500 epochs of 4,000)",
        lambda c: dataclasses.replace(c, total_steps=3 * c.total_steps)),
    "fused_loss": Candidate(
        "each member's losses act with eq. (3)'s executed phi (own output live, the other "
        "members' fixed, times the LQR prior) instead of its own pi_m",
        "Algorithm 1 is silent on which policy the SAC update's actions come from",
        lambda c: dataclasses.replace(c, actor_loss_at="fused")),
    "target_entropy_-3": Candidate(
        "target entropy -3 instead of -act_dim = -1 (narrower members: smaller var_Pi, "
        "larger w)", "the paper says 'automatic temperature' and gives no target",
        _sac(target_entropy=-3.0)),
    "alpha_max_0.2": Candidate(
        "temperature bounded at alpha <= 0.2", "the paper gives no bound (BCF's alpha "
        "diverged in Table II)", _sac(alpha_max=0.2)),
    "reward_scale_10": Candidate(
        "rewards x 10 in the critic target (the entropy bonus 10 x smaller against Q)",
        "the paper is silent on reward scaling", _sac(reward_scale=10.0)),
    "obs_norm": Candidate(
        "the networks take running-normalised observations (per-entry mean and std of "
        "everything collected; the exported actor folds them into its first layer)",
        "the paper is silent on observation normalisation",
        lambda c: dataclasses.replace(c, normalize_obs=True)),
    "prior_torque_units": Candidate(
        "eq. (3)'s prior mean in the actuator's normalized units, mu_H = tau_LQR / 8 N m "
        "(the wheel torque limit) instead of tau_LQR / 1 N m (the residual's bound): the "
        "prior's copy of the LQR inside the residual's tanh, (1 - w) mu_H, no longer "
        "saturates it (results/prior_mean.md: with mu_Pi = 0 and w = 1/3 that copy alone "
        "gives the LQR's loop a 0.5 m/s velocity RMSE)",
        "the paper gives mu_H as 'the original action from LQR' and no units for it or "
        "for the residual's bound", lambda c: dataclasses.replace(c, prior_units="torque_limit")),
}
CANDIDATES["prior_torque_units+paper_schedule"] = Candidate(
    "both: mu_H = tau_LQR / 8 N m and the paper preset's schedule (the best CPU-size "
    "schedule, `paper_schedule`)", "the two readings above together",
    lambda c: dataclasses.replace(_paper_schedule(c), prior_units="torque_limit"))
CANDIDATES["prior_torque_units+replay_ratio_64"] = Candidate(
    "both: mu_H = tau_LQR / 8 N m and the paper's replay ratio in the preset's shape (the "
    "best GPU-size schedule, `replay_ratio_64`)", "the two readings above together",
    lambda c: dataclasses.replace(_paper_replay_ratio(c), prior_units="torque_limit"))
CANDIDATES["prior_torque_units+fused_loss"] = Candidate(
    "both: mu_H = tau_LQR / 8 N m and each member's losses at eq. (3)'s executed phi: "
    "trained at their own samples, the members learn the residual that would be best "
    "executed alone, and eq. (3) executes w times it (plus the prior's share)",
    "the two readings above together",
    lambda c: dataclasses.replace(c, prior_units="torque_limit", actor_loss_at="fused"))


def _reward_k(k: float):
    return lambda c: dataclasses.replace(c, env=dataclasses.replace(c.env, reward_k=(k, k)))


CANDIDATES.update({
    "reward_k_1": Candidate(
        "eq. (6)'s tracking weight K = [1, 1] instead of [0.1, 0.1] in training (the "
        "evaluation scores every candidate with the paper's K)",
        "eq. (6) gives K = [0.1, 0.1]; results/reward_terms.md measures that at that K the "
        "correction earns +8 from the tracking term and a blind U(-1, 1) residual +87 from "
        "the indicator, so this asks whether the learner takes the correction once the "
        "tracking term outweighs chattering", _reward_k(1.0), inside=False),
    "prior_torque_units+sigma_h2_4": Candidate(
        "mu_H = tau_LQR / 8 N m (the default) and eq. (3)'s prior variance sigma_H^2 = 4 "
        "instead of 0.4, in training and execution: w = sigma_H^2 / (sigma_H^2 + var_Pi) "
        "near 0.9 instead of 0.4-0.7",
        "eq. (3) gives sigma_H^2 = 0.4; results/execution_rules.md measures that the "
        "shipped policy's members track at 0.63 x the LQR as their plain mean and at 0.76 x "
        "through eq. (3)'s fusion (0.65 x executed at sigma_H^2 = 4), so this asks what a "
        "training with the weaker prior learns",
        lambda c: dataclasses.replace(c, prior_units="torque_limit", sigma_h2=4.0),
        inside=False),
    "prior_torque_units+lean_physics": Candidate(
        "mu_H = tau_LQR / 8 N m (the default) trained on the lean physics, MuJoCo's Newton "
        "solver at 2 iterations instead of 4, and evaluated on the default's (every "
        "candidate is evaluated on the script's physics)",
        "a simulator setting, not the paper's: docs/design.md measures that it keeps the "
        "LQR's cells within 0.16 % and takes a training iteration's device work to 0.89 x "
        "the default's; "
        "this asks whether a policy trained on it loses anything",
        lambda c: dataclasses.replace(c, prior_units="torque_limit", env=dataclasses.replace(
            c.env, sim=dataclasses.replace(c.env.sim, iterations=2)))),
})


def config_of(name: str, sz):
    """The candidate's TrainConfig. Each changes the baseline, eq. (3)'s prior in action
    units (the default when the candidates were first measured; torque_limit, Hybrid
    LMC's default since, is the candidate prior_torque_units)."""
    base = dataclasses.replace(C.train_config("hybrid_lmc", ("velocity",), sz),
                               prior_units="action")
    return CANDIDATES[name].change(base)


def evaluate(cfg, tr, trials: int, sim) -> dict:
    """Each run's best model and the LQR on ``trials`` trials of Task 2 case 1, in the
    training's env with eq. (6)'s K and the physics ``sim`` (the script's: a candidate
    that trains on other physics is scored on these)."""
    env = dataclasses.replace(tr.env_config, reward_k=REWARD_K, sim=sim)
    hyb = C.evaluate_grid(env, tr.spec, tr.actor_params, [1.0] * len(tr.runs),
                          ("velocity",), cases=("case1",), trials=trials)
    lqr = C.evaluate_grid(env, None, np.zeros((1,)), [1.0], ("velocity",),
                          cases=("case1",), trials=trials, lqr_only=True)
    h = hyb.rmse[:, 0, 0]  # (seeds, trials, 4)
    q = lqr.rmse[0, 0, 0].mean(axis=0)  # (4,)
    last = [r for r in tr.records if "eval_w" in r]
    w = {}
    for r in last:
        w[r.get("run")] = r["eval_w"]  # each run's last evaluation
    return {
        "position_ratio": (h[..., 0].mean(axis=1) / q[0]).tolist(),
        "pitch_ratio": (h[..., 2].mean(axis=1) / q[2]).tolist(),
        "position": h[..., 0].mean(axis=1).tolist(),
        "pitch": h[..., 2].mean(axis=1).tolist(),
        "lqr_position": float(q[0]), "lqr_pitch": float(q[2]),
        "fell": float(hyb.fell.sum()), "lqr_fell": float(lqr.fell.sum()),
        "return": hyb.ret[:, 0, 0].mean(axis=1).tolist(), "lqr_return": float(lqr.ret.mean()),
        "eval_w_last": [float(v) for v in w.values()],
        "train_s": tr.train_s, "measured": C.provenance(),
        "config": {"num_envs": cfg.num_envs, "collect_steps": cfg.collect_steps,
                   "grad_steps": cfg.grad_steps, "batch_size": cfg.batch_size,
                   "total_steps": cfg.total_steps, "actor_loss_at": cfg.actor_loss_at,
                   "normalize_obs": cfg.normalize_obs, "reward_k": list(cfg.env.reward_k),
                   "solver_iterations": cfg.env.sim.iterations,
                   "sac": dataclasses.asdict(cfg.sac)},
    }


def _pm(v) -> str:
    v = np.asarray(v, float)
    return f"{v.mean():.3f} ± {v.std():.3f}" if v.size > 1 else f"{v.mean():.3f}"


def table(results: dict) -> str:
    lines = ["| candidate | env steps a run | position / LQR | pitch / LQR | falls | return "
             "(LQR) | w at the last evaluation | training s | card, commit, date |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in CANDIDATES:
        if name not in results:
            continue
        r = results[name]
        w = _pm(r["eval_w_last"]) if r["eval_w_last"] else "-"
        lines.append(f"| {name} | {r['config']['total_steps']:,} | "
                     f"{_pm(r['position_ratio'])} | {_pm(r['pitch_ratio'])} | "
                     f"{r['fell']:.0f} | {np.mean(r['return']):.0f} ({r['lqr_return']:.0f}) | "
                     f"{w} | "
                     f"{r['train_s']:.0f} | {_measured(r)} |")
    return "\n".join(lines)


def _measured(r: dict) -> str:
    m = r.get("measured")
    return f"{m['card']}, {m['commit']}, {m['date']}" if m else "not recorded"


def plot(results: dict, path: str) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in CANDIDATES if n in results]
    fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(names)), 3.6))
    for i, n in enumerate(names):
        v = np.asarray(results[n]["position_ratio"])
        ax.bar(i, v.mean(), color="C0", alpha=0.5)
        ax.plot(np.full(v.shape, i), v, "k.", ms=5)
    ax.axhline(1.0, color="k", ls="--", lw=1, label="LQR")
    ax.axhline(TARGET, color="C3", ls=":", lw=1.2, label=f"goal {TARGET} x LQR")
    ax.set_xticks(range(len(names)), names, rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("position RMSE / LQR's")
    ax.set_title("Hybrid LMC, Task 2 case 1: each candidate (dots: seeds)")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def _load(path: str) -> dict:
    try:
        return json.load(open(path))["results"]
    except (OSError, ValueError, KeyError):
        return {}


def main(argv=None) -> int:
    extra = (("--candidates", dict(default="baseline,fused_loss", type=lambda s: C.choice_list(
        "--candidates", s, CANDIDATES), help=f"comma list of: {', '.join(CANDIDATES)}")),
             ("--rerun", dict(action="store_true", help="retrain candidates already in the "
                                                       "results JSON")))
    a = C.parse_args(__doc__.splitlines()[0], argv, extra, trains=True)
    sz = C.size_of(a)
    trials = a.trials or (2 if a.quick else TRIALS)
    work = a.work_dir or os.path.join(a.out_dir, "runs", NAME)
    js = os.path.join(a.out_dir, f"{NAME}.json")
    results, t0, train_s = _load(js), time.monotonic(), 0.0
    sim = config_of("baseline", sz).env.sim  # the script's physics: every candidate's score
    try:
        for name in a.candidates:
            if name in results and not a.rerun:
                print(f"{name}: in {js} already (--rerun retrains it)")
                continue
            cfg = config_of(name, sz)
            tr = C.train_group(cfg, loop.make_runs(cfg, sz.seeds), os.path.join(work, name))
            results[name] = evaluate(cfg, tr, trials, sim)
            train_s += tr.train_s
            print(f"{name}: position / LQR {_pm(results[name]['position_ratio'])}")
            _write(a, sz, results, time.monotonic() - t0, train_s, trials)
    except KeyboardInterrupt:
        print("stopped: the finished candidates are written", file=sys.stderr)
        return 130
    if not results:
        raise UserError("no candidate ran")
    _write(a, sz, results, time.monotonic() - t0, train_s, trials)
    return 0


def _write(a, sz, results, wall, train_s, trials):
    md_path = os.path.join(a.out_dir, f"{NAME}.md")
    head = C.header("Learning candidates: Hybrid LMC on Task 2 case 1 (issue 25, item 2)",
                    sz, a.quick, wall, train_s)
    rows = "\n".join(f"- **{n}**: {c.what}. "
                     + ("Within the paper: " if c.inside else "OUTSIDE the paper (measured, "
                        "never a default): ") + f"{c.reading}."
                     for n, c in CANDIDATES.items())
    good = [n + ("" if CANDIDATES[n].inside else " (outside the paper)")
            for n, r in results.items() if n in CANDIDATES
            and np.mean(r["position_ratio"]) <= TARGET
            and r["fell"] == 0 and np.mean(r["pitch_ratio"]) <= 1.0]
    verdict = (f"Candidates at the goal (position <= {TARGET} x the LQR, pitch <= the LQR's, no "
               f"fall): {', '.join(good) if good else 'none'}.")
    text = (f"{head}- evaluation: {trials} trials of Task 2 case 1 per run (each run's best "
            f"model), the LQR on the same trials\n\n## Candidates\n\n{rows}\n\n## Results\n\n"
            f"mean ± std over seeds; ratios are each seed's RMSE over the LQR's on the same "
            f"trials.\n\n{table(results)}\n\n{verdict}\n\n![candidates]({NAME}.png)\n\n"
            f"## Discussion\n\n"
            + C.keep_section(md_path, "Discussion", "(to be written after reading the numbers)\n"))
    plot(results, os.path.join(a.out_dir, f"{NAME}.png"))
    C.write(a.out_dir, f"{NAME}.json", json.dumps({"results": results}, indent=1))
    C.write(a.out_dir, f"{NAME}.md", text)


if __name__ == "__main__":
    C.run_script(main)
