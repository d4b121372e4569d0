"""How the ``fast`` preset was chosen: Hybrid LMC on Task 2 (velocity), case 1, one seed,
trained with each candidate schedule (envs, env steps per iteration, gradient steps per
iteration, batch) for the same wall-clock budget; which gets to a good policy first.

"Good" is measured on the trainer's own deterministic evaluation (the same trials for
every point and for the LQR): the wall-clock (compilation included, evaluation time left
out, as bench section 3 counts it) until the position RMSE is at or below the LQR's with
no trial falling, is at or below 0.95 x the LQR's, and until it is at or below 0.6 x the
LQR's (the bench's target); only trained evaluations count (the untrained Hybrid LMC is
the LQR plus a small residual: 1.12 x the LQR's RMSE on this evaluation, H100 and CPU).

    python experiments/fast_preset_sweep.py                 # GPU: the default grid
    python experiments/fast_preset_sweep.py --quick         # CPU smoke run (two tiny points)
    python experiments/fast_preset_sweep.py --points "num_envs=512,grad_steps=16;num_envs=2048"
    python experiments/fast_preset_sweep.py --points "sigma_h2=0.4;sigma_h2=4;members=1"

A point may set any TrainConfig field, SAC hyperparameter (lr, init_alpha, gamma,
polyak, reward_scale) or eq. (6)'s tracking weights (reward_k=5x5); the second line: the
fast preset with another LQR prior variance, eq. (3), or one member. Fields outside the
schedule are shown in the table's "other settings" column and in the labels.
"""

from __future__ import annotations

import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402

from hybrid_lmc_jax import bench as B  # noqa: E402
from hybrid_lmc_jax.evaluation.plots import save_figure  # noqa: E402
from hybrid_lmc_jax.fileio import clean_json  # noqa: E402
from hybrid_lmc_jax.training import loop  # noqa: E402
from hybrid_lmc_jax.training.trainer import resolved_members  # noqa: E402

NAME = "fast_preset_sweep"
# the GPU grid around the preset (512 envs, 1 step, 16 updates of batch 256): more data
# per update, more updates per datum, larger batches, fewer envs. Replay ratio (gradient
# samples per collected transition, G x batch / (N K)): 8, 2, 16, 16, 64 (the paper's
# schedule: 1,000 x 64 / 1,000), 16
GPU_POINTS = (
    "num_envs=512,collect_steps=1,grad_steps=16,batch_size=256",
    "num_envs=2048,collect_steps=1,grad_steps=16,batch_size=256",
    "num_envs=512,collect_steps=1,grad_steps=32,batch_size=256",
    "num_envs=512,collect_steps=1,grad_steps=8,batch_size=1024",
    "num_envs=128,collect_steps=1,grad_steps=32,batch_size=256",
    "num_envs=2048,collect_steps=1,grad_steps=32,batch_size=1024",
)
QUICK_POINTS = ("num_envs=8,grad_steps=2", "num_envs=16,grad_steps=4")
KEYS = ("num_envs", "collect_steps", "grad_steps", "batch_size")
GOOD_FACTORS = (0.95, B.TARGET_RMSE_FACTOR)  # the untrained Hybrid LMC: 1.12 x the LQR


class SweepError(ValueError):
    """A bad --points or --seconds (one line, exit 2)."""


def parse_points(text: str | None, quick: bool) -> list[tuple[tuple[str, object], ...]]:
    """';'-separated points, each a bench ``--train`` override list."""
    items = [p for p in (text.split(";") if text else
                         (QUICK_POINTS if quick else GPU_POINTS)) if p.strip()]
    if not items:
        raise SweepError("--points: no point given")
    try:
        return [B.parse_train_overrides(p) for p in items]
    except B.BenchError as e:
        raise SweepError(str(e).replace("--train", "--points")) from None


def to_key(f: float) -> str:
    """The summary key of the wall-clock to ``f`` x the LQR's position RMSE."""
    return f"seconds_to_{f:g}_lqr"


def first_good(curve: list[dict], target: float) -> dict | None:
    """The first trained evaluation with position RMSE <= ``target`` and no trial falling."""
    for p in B.trained(curve):
        if p["eval_rmse_position"] <= target and p["eval_fell"] == 0:
            return p
    return None


def summarize(cfg, res, lqr_rmse: float, over=()) -> dict:
    """The point's figures; ``over``: its overrides, those outside the schedule's KEYS
    (sigma_h2, members, ...) kept as ``other`` so that points differing only there are
    told apart in the table, the plot and the ranking."""
    curve = res["curve"]
    trained = B.trained(curve)
    best = min(trained or curve, key=lambda p: (p["eval_fell"] > 0, p["eval_rmse_position"]))
    out = {"config": {k: getattr(cfg, k) for k in KEYS},
           "other": {k: (list(v) if isinstance(v, tuple) else v) for k, v in over
                     if k not in KEYS},
           "compile_s": res["compile_s"]["training"], "stopped": res["stopped"],
           "env_steps": curve[-1]["env_steps"], "wall_s": curve[-1]["wall_s"],
           "env_steps_per_s": (trained[-1]["env_steps"] / trained[-1]["train_s"]
                               if trained and trained[-1]["train_s"] > 0 else None),
           "best_rmse_position": best["eval_rmse_position"],
           "best_ratio_to_lqr": best["eval_rmse_position"] / lqr_rmse,
           "best_fell": best["eval_fell"], "best_at_s": best["wall_s"],
           "best_at_env_steps": best["env_steps"]}
    for f in GOOD_FACTORS:
        hit = first_good(curve, f * lqr_rmse)
        out[to_key(f)] = hit["wall_s"] if hit else None
        out[f"env_steps_to_{f:g}_lqr"] = hit["env_steps"] if hit else None
    return out


def run_point(plan, over, seconds: float, steps: int, budget, eval_every: int = 1):
    cfg = B.train_config(plan, "hybrid_lmc", **dict(over))
    tag = ",".join(f"{k}={getattr(cfg, k)}" for k in KEYS) + ": "
    res = B.train_curve(cfg, loop.make_runs(cfg), steps, seconds, budget, tag=tag,
                        eval_every=eval_every)
    return cfg, res


def _other(summary: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in summary.get("other", {}).items())


def _label(summary: dict) -> str:
    r = summary["config"]
    other = _other(summary)
    return (f"N={r['num_envs']} K={r['collect_steps']} G={r['grad_steps']} "
            f"B={r['batch_size']}" + (f" {other}" if other else ""))


def plot(points, lqr_rmse: float, path: str) -> str:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.subplots()
    for p in points:
        xs = [c["wall_s"] for c in p["curve"]]
        ys = [c["eval_rmse_position"] / lqr_rmse for c in p["curve"]]
        ax.plot(xs, ys, marker=".", label=_label(p["summary"]))
    for f, style in zip(GOOD_FACTORS, ("--", ":"), strict=True):
        ax.axhline(f, color="k", ls=style, lw=0.8, label=f"{f:g} x LQR")
    ax.set_yscale("log")
    ax.set_xlabel("wall-clock s (compilation included, evaluations left out)")
    ax.set_ylabel("eval position RMSE / LQR's")
    ax.set_title("Hybrid LMC, velocity, case 1: schedules of the fast preset")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def _s(x) -> str:
    return "not reached" if x is None else f"{x:.0f} s"


def replay_ratio(c: dict) -> float:
    """Gradient samples per collected transition of a member: G x batch / (N x K)."""
    return c["grad_steps"] * c["batch_size"] / (c["num_envs"] * c["collect_steps"])


def table(points) -> str:
    to = " | ".join(f"to <= {f:g} x LQR" for f in GOOD_FACTORS)
    lines = ["| N envs | K | G | batch | other settings | replay ratio | compile s "
             f"| env steps/s | env steps run | best RMSE / LQR (at s) | {to} | stopped |",
             "|" + "---|" * (11 + len(GOOD_FACTORS))]
    for p in points:
        s, c = p["summary"], p["summary"]["config"]
        rate = f"{s['env_steps_per_s']:,.0f}" if s["env_steps_per_s"] else "-"
        lines.append(
            f"| {c['num_envs']} | {c['collect_steps']} | {c['grad_steps']} | {c['batch_size']} "
            f"| {_other(s) or '-'} | {replay_ratio(c):g} | {s['compile_s']:.0f} | {rate} "
            f"| {s['env_steps']:,} | "
            f"{s['best_ratio_to_lqr']:.3f}{' (fell)' if s['best_fell'] else ''} "
            f"({s['best_at_s']:.0f}) | "
            + " | ".join(_s(s[to_key(f)]) for f in GOOD_FACTORS) + f" | {s['stopped']} |")
    return "\n".join(lines)


def ranking(points) -> str:
    f0 = GOOD_FACTORS[0]

    def key(p):
        s = p["summary"]
        t = s[to_key(f0)]
        return (t is None, t if t is not None else 0.0, s["best_ratio_to_lqr"])

    best = sorted(points, key=key)[0]["summary"]
    when = best[to_key(f0)]
    how = (f"reached {f0:g} x the LQR's position RMSE first, after {when:.0f} s"
           if when is not None else
           f"no point reached {f0:g} x the LQR's within the budget; this one came closest, "
           f"{best['best_ratio_to_lqr']:.3f} x the LQR's")
    return f"Fastest to a good policy: {_label(best)} ({how}).\n"


def main(argv=None) -> int:
    extra = (("--points", dict(default=None, metavar="P1;P2;...",
                               help="';'-separated points, each KEY=VALUE,... of TrainConfig "
                                    "fields (default: the GPU grid, or two tiny points "
                                    "with --quick)")),
             ("--seconds", dict(type=float, default=None,
                                help="wall-clock per point, compilation included "
                                     "(default 100, quick 15)")),
             ("--eval-every", dict(type=int, default=1, metavar="C",
                                   help="evaluate after every C-th chunk and the last "
                                        "(default 1; on the H100 an evaluation took ~3 s "
                                        "against ~1.1 s of training per chunk)")))
    a = C.parse_args(__doc__.splitlines()[0], argv, extra)
    try:
        points = parse_points(a.points, a.quick)
        seconds = a.seconds if a.seconds is not None else (15.0 if a.quick else 100.0)
        if not seconds > 0:
            raise SweepError(f"--seconds must be > 0, got {a.seconds}")
        if a.eval_every < 1:
            raise SweepError(f"--eval-every must be >= 1, got {a.eval_every}")
    except SweepError as e:
        print(f"{NAME}: {e}", file=sys.stderr)
        return 2
    plan = B.make_plan(B.options(quick=a.quick))
    steps = a.steps or (400 if a.quick else 10_000_000)
    t0 = time.monotonic()
    lqr = B.lqr_evaluation(B.train_config(plan, "hybrid_lmc", **dict(points[0])))
    out = []
    for i, over in enumerate(points):
        # the point's own wall-clock decides; the bench's budget (which stops a section
        # before a chunk that would overrun it) only guards against a run away
        budget = B.Budget(4 * seconds + 600.0)
        try:
            cfg, res = run_point(plan, over, seconds, steps, budget, a.eval_every)
        except KeyboardInterrupt:  # Ctrl-C or a job's deadline (SIGINT): keep what is done
            what = ",".join(f"{k}={v}" for k, v in over)
            print(f"{NAME}: interrupted during point {i + 1} of {len(points)} ({what}); "
                  f"the {len(out)} finished points are in {a.out_dir}", file=sys.stderr)
            return 130
        out.append({"summary": summarize(cfg, res, lqr["eval_rmse_position"], over),
                    "curve": res["curve"], "memory_plan": res["memory_plan"]})
        # after every point: a run stopped later (a job's time limit) keeps these
        md = write_results(a, out, lqr, cfg, seconds, steps, time.monotonic() - t0,
                           pending=len(points) - i - 1)
    print(f"wrote {md} ({time.monotonic() - t0:.0f} s)")
    return 0


def _every(c: int) -> str:
    return "every chunk" if c == 1 else f"every {c} chunks and after the last"


def write_results(a, out, lqr, cfg, seconds, steps, wall, pending) -> str:
    lqr_rmse = lqr["eval_rmse_position"]
    os.makedirs(a.out_dir, exist_ok=True)
    plot(out, lqr_rmse, os.path.join(a.out_dir, NAME + ".png"))
    sz = C.size(a.quick, 1, steps)._replace(trials=cfg.eval_trials,
                                            episode_time=cfg.env.episode_time)
    md = os.path.join(a.out_dir, NAME + ".md")
    left = f" ({pending} more points were to come: not run)\n" if pending else "\n"
    text = "\n".join([
        C.header("The fast preset: wall-clock to a good policy by schedule", sz, a.quick,
                 wall, sum(p["curve"][-1]["train_s"] for p in out),
                 mode=None if a.quick else  # quick: the usual QUICK line
                 f"sweep: every point {seconds:g} s of wall-clock or {steps:,} env steps, "
                 f"whichever comes first"),
        f"Hybrid LMC (M = {resolved_members(cfg)}), Task 2 velocity, case 1, one seed; every "
        f"point trains for {seconds:g} s of wall-clock (compilation included, evaluation "
        f"time left out) and is evaluated after {_every(a.eval_every)}. LQR on the same "
        f"evaluation: position RMSE {lqr_rmse:.4f} m. N envs, K env steps per iteration, G gradient "
        f"steps of every member per iteration, batch per member; replay ratio = G x batch / "
        f"(N K), the gradient samples per collected transition.\n",
        table(out) + left, f"![curves]({NAME}.png)\n", "## Summary\n\n" + ranking(out),
        "## Discussion\n\n" + C.keep_section(md, "Discussion", "(to be written)\n")])
    C.write(a.out_dir, NAME + ".md", text)
    C.write(a.out_dir, NAME + ".json", json.dumps(clean_json(
        {"points": out, "lqr": lqr, "seconds_per_point": seconds, "eval_every": a.eval_every,
         "wall_s": wall, "pending_points": pending, "quick": a.quick,
         "commit": C.git_commit()}),
        indent=1) + "\n")
    return md


if __name__ == "__main__":
    sys.exit(main())
