"""Learning dynamics of a finished training, from its own log: where the time to target goes.

Reads a training directory's ``config.json`` and ``metrics.jsonl`` (every chunk's
records; nothing is retrained) and evaluates the LQR once on the same trials as the
training's own evaluations (an ``lqr`` program with the same runs: the same seeds, so the
same evaluation keys), then reports, per evaluated chunk, over the runs (seeds):

* SAC's temperature alpha and the policies' entropy against its target (-act_dim),
* the mixture variance var_Pi of eqs. (4)-(5) during collection and, for the fused
  methods, the share of the ensemble's mean in eq. (3)'s mu_phi at that variance,
  sigma_H^2 / (sigma_H^2 + var_Pi) (the rest is the LQR prior's mu_H),
* the evaluation's position RMSE as a multiple of the LQR's, and its return,

and when each run first reaches 1.0 x, 0.95 x and 0.6 x the LQR (bench section 3's target).

    python experiments/learning_dynamics.py     # Table II's Hybrid LMC (5 seeds, H100 log)
    python experiments/learning_dynamics.py --log runs/train --out-dir /tmp/ld
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402

from hybrid_lmc_jax import bench as B  # noqa: E402
from hybrid_lmc_jax.cliutil import UserError  # noqa: E402
from hybrid_lmc_jax.evaluation.plots import save_figure  # noqa: E402
from hybrid_lmc_jax.fileio import clean_json  # noqa: E402
from hybrid_lmc_jax.methods import get_method  # noqa: E402
from hybrid_lmc_jax.run_train import training_config  # noqa: E402

NAME = "learning_dynamics"
DEFAULT_LOG = os.path.join(C.ROOT, "experiments", "results", "wip_plant", "gpu_h100_full",
                           "logs",
                           "training", "table2_hybrid_lmc")
FRACTIONS = (1.0, 0.95, 0.6)  # of the LQR's position RMSE; 0.6: bench section 3's target


class LogError(Exception):
    """A training directory this script cannot read (one line, exit 2)."""


def load(log_dir: str, prefix: str = ""):
    """(TrainConfig, runs, {run name: [evaluated records, by env steps]}) of the runs whose
    names start with ``prefix`` (all by default)."""
    if not os.path.isdir(log_dir):
        raise LogError(f"--log {log_dir}: no such directory")
    try:
        cfg, runs = training_config(log_dir, f"--log {log_dir}")
    except UserError as e:
        raise LogError(str(e)) from None
    runs = [r for r in runs if r.name.startswith(prefix)]
    if not runs:
        raise LogError(f"--runs {prefix}: no run of {log_dir} starts so")
    if get_method(cfg.method).learner != "sac":
        raise LogError(f"--log {log_dir}: method {cfg.method} has no SAC temperature "
                       f"(use a sac, sac_lqr, bcf or hybrid_lmc training)")
    path = os.path.join(log_dir, "metrics.jsonl")
    if not os.path.isfile(path):
        raise LogError(f"--log {log_dir}: no metrics.jsonl there")
    by_run: dict[str, dict[float, dict]] = {r.name: {} for r in runs}
    for rec in C.read_jsonl(path):
        if rec.get("run") in by_run and rec.get("eval_rmse_position") is not None:
            by_run[rec["run"]][float(rec["env_steps"])] = rec  # a resumed chunk: the last
    if not all(by_run.values()):
        missing = [k for k, v in by_run.items() if not v]
        raise LogError(f"--log {log_dir}: no evaluated chunk for run(s) {', '.join(missing)}")
    return cfg, runs, {k: [v[s] for s in sorted(v)] for k, v in by_run.items()}


def lqr_rmse(cfg, runs) -> dict[str, dict[str, float]]:
    """Each run's LQR position and velocity RMSE on the training's own evaluation trials."""
    recs = B.lqr_evaluations(cfg, runs)
    return {r.name: {k: rec[f"eval_rmse_{k}"] for k in ("position", "velocity")}
            for r, rec in zip(runs, recs, strict=True)}


def series(cfg, recs: dict[str, list[dict]], lqr: dict[str, dict[str, float]]) -> dict:
    """Arrays (runs, evaluations) of every reported quantity, on the env steps that every
    run has evaluated (their common steps are the axis)."""
    steps = sorted(set.intersection(*(set(float(r["env_steps"]) for r in v)
                                      for v in recs.values())))
    names = list(recs)

    def grid(fn):
        return np.array([[fn(name, r) for r in recs[name] if float(r["env_steps"]) in steps]
                         for name in names], np.float64)

    fused = get_method(cfg.method).fusion == "fused"
    var_pi = grid(lambda n, r: r.get("var_pi", np.nan) if fused else np.nan)  # eqs. (4)-(5)
    return {"runs": names, "env_steps": steps,
            "wall_s": grid(lambda n, r: r.get("wall_s", np.nan)),
            "alpha": grid(lambda n, r: r.get("alpha", np.nan)),
            "entropy": grid(lambda n, r: r.get("entropy", np.nan)),
            "var_pi": var_pi,
            "ensemble_share": (cfg.sigma_h2 / (cfg.sigma_h2 + var_pi) if fused
                               else np.full_like(var_pi, np.nan)),
            "ratio": grid(lambda n, r: r["eval_rmse_position"] / lqr[n]["position"]),
            "velocity_ratio": grid(lambda n, r: r.get("eval_rmse_velocity", np.nan)
                                   / lqr[n]["velocity"]),
            "fell": grid(lambda n, r: r.get("eval_fell", 0.0)),
            "return": grid(lambda n, r: r.get("eval_return", np.nan))}


def first_steps(s: dict, f: float) -> list[float | None]:
    """Per run: the env steps of its first evaluation at <= f x the LQR, none falling."""
    out = []
    for ratio, fell in zip(s["ratio"], s["fell"], strict=True):
        hit = np.flatnonzero((ratio <= f) & (fell == 0))
        out.append(s["env_steps"][hit[0]] if hit.size else None)
    return out


def entropy_settled(s: dict, target: float, tol: float = 0.1) -> float | None:
    """Env steps at which the median entropy first comes within ``tol`` of its target."""
    med = np.median(s["entropy"], axis=0)
    hit = np.flatnonzero(np.abs(med - target) <= tol)
    return s["env_steps"][hit[0]] if hit.size else None


def summary(cfg, s: dict, method: str | None = None) -> dict:
    """``method``: the runs' own (a group's log may hold several; default cfg.method)."""
    target = float(cfg.sac.target_entropy if cfg.sac.target_entropy is not None else -1.0)
    settled = entropy_settled(s, target)
    i = s["env_steps"].index(settled) if settled is not None else None
    # the best evaluation of each run among those where no trial fell (None: all fell)
    best = [int(np.argmin(np.where(fell == 0, r, np.inf))) if np.any(fell == 0) else None
            for r, fell in zip(s["ratio"], s["fell"], strict=True)]
    return {"target_entropy": target, "entropy_settled_steps": settled,
            "alpha_when_settled": (float(np.median(s["alpha"][:, i])) if i is not None
                                   else None),
            "first_steps": {f"{f:g}": first_steps(s, f) for f in FRACTIONS},
            "best_ratio": [None if b is None else float(r[b])
                           for r, b in zip(s["ratio"], best, strict=True)],
            "best_ratio_steps": [None if b is None else s["env_steps"][b] for b in best],
            "sigma_h2": cfg.sigma_h2, "method": method or cfg.method}


def _med_range(row: np.ndarray, fmt: str) -> str:
    if np.all(np.isnan(row)):
        return "n/a"
    lo, med, hi = np.nanmin(row), np.nanmedian(row), np.nanmax(row)
    return f"{med:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]" if row.size > 1 else f"{med:{fmt}}"


def table(s: dict, every: int) -> str:
    head = ("| env steps | wall s (training's clock) | alpha | entropy | var_Pi | "
            "ensemble share of mu_phi | position RMSE x LQR | velocity RMSE x LQR | return | "
            "runs <= 0.6 x |\n|---|---|---|---|---|---|---|---|---|---|\n")
    n = len(s["env_steps"])
    rows = []
    for j in sorted(set(range(0, n, every)) | {n - 1}):
        col = {k: s[k][:, j] for k in ("wall_s", "alpha", "entropy", "var_pi",
                                        "ensemble_share", "ratio", "velocity_ratio",
                                        "return")}
        hits = int(np.sum((col["ratio"] <= 0.6) & (s["fell"][:, j] == 0)))
        rows.append(f"| {s['env_steps'][j]:,.0f} | {np.nanmedian(col['wall_s']):.0f} | "
                    f"{_med_range(col['alpha'], '.3f')} | {_med_range(col['entropy'], '.2f')} | "
                    f"{_med_range(col['var_pi'], '.2f')} | "
                    f"{_med_range(col['ensemble_share'], '.2f')} | "
                    f"{_med_range(col['ratio'], '.2f')} | "
                    f"{_med_range(col['velocity_ratio'], '.2f')} | "
                    f"{_med_range(col['return'], '.0f')} | "
                    f"{hits} of {len(s['runs'])} |")
    return head + "\n".join(rows) + "\n"


def run_lines(s: dict, sm: dict) -> str:
    out = ["| run | best position RMSE x LQR, no trial falling (env steps) | " +
           " | ".join(f"first <= {f:g} x" for f in FRACTIONS) + " |",
           "|---|---|" + "---|" * len(FRACTIONS)]
    for k, name in enumerate(s["runs"]):
        firsts = [sm["first_steps"][f"{f:g}"][k] for f in FRACTIONS]
        b = sm["best_ratio"][k]
        best = ("every evaluation fell" if b is None
                else f"{b:.2f} ({sm['best_ratio_steps'][k]:,.0f})")
        out.append(f"| {name} | {best} | "
                   + " | ".join("never" if v is None else f"{v:,.0f}" for v in firsts) + " |")
    return "\n".join(out) + "\n"


def plot(s: dict, sm: dict, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.asarray(s["env_steps"]) / 1e3
    panels = [("alpha", "SAC temperature alpha", None), ("entropy", "entropy",
                                                         sm["target_entropy"]),
              ("ensemble_share", "ensemble share of mu_phi (eq. 3)", None),
              ("ratio", "position RMSE x LQR", 0.6)]
    panels = [p for p in panels if not np.all(np.isnan(s[p[0]]))]  # no share unless fused
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 9), sharex=True)
    for ax, (key, label, line) in zip(axes, panels, strict=True):
        for row in s[key]:
            ax.plot(x, row, lw=0.7, alpha=0.5)
        ax.plot(x, np.nanmedian(s[key], axis=0), "k", lw=2, label="median over runs")
        if line is not None:
            ax.axhline(line, ls="--", c="r", lw=1, label="target")
        if key == "ratio":
            ax.axhline(1.0, ls=":", c="gray", lw=1, label="the LQR")
        if key == "alpha":
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].legend(fontsize=8)
    axes[-1].set_xlabel("env steps per run (thousands)")
    fig.suptitle(f"{sm['method']}: learning dynamics ({len(s['runs'])} runs)")
    fig.tight_layout()
    out = save_figure(fig, path)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    extra = (("--log", dict(default=DEFAULT_LOG, metavar="DIR",
                            help="a training directory (config.json, metrics.jsonl); default: "
                                 "Table II's Hybrid LMC group, trained on one H100")),
             ("--runs", dict(default="", metavar="PREFIX",
                             help="only the runs whose names start with PREFIX, e.g. "
                                  "sac_lqr_velocity_ (default: all); the outputs are then "
                                  "named learning_dynamics_PREFIX")),
             ("--every", dict(type=int, default=2, metavar="C",
                              help="table rows: every C-th evaluation and the last (default 2)")))
    a = C.parse_args(__doc__.splitlines()[0], argv, extra)
    try:
        if a.every < 1:
            raise LogError(f"--every must be >= 1, got {a.every}")
        cfg, runs, recs = load(a.log, a.runs)
    except LogError as e:
        print(f"{NAME}: {e}", file=sys.stderr)
        return 2
    name = NAME + (f"_{a.runs.strip('_')}" if a.runs else "")
    method = runs[0].method or cfg.method  # a group's runs may differ in method (sac_lqr)
    t0 = time.monotonic()
    lqr = lqr_rmse(cfg, runs)
    s = series(cfg, recs, lqr)
    sm = summary(cfg, s, method)
    wall = time.monotonic() - t0
    doc = {"log": os.path.relpath(a.log, C.ROOT), "runs_prefix": a.runs,
           "lqr_rmse": lqr, "summary": sm,
           "series": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                      for k, v in s.items()}, "wall_s": wall}
    C.write(a.out_dir, f"{name}.json", json.dumps(clean_json(doc), indent=1) + "\n")
    plot(s, sm, os.path.join(a.out_dir, f"{name}.png"))
    md = os.path.join(a.out_dir, f"{name}.md")
    discussion = C.keep_section(md, "Discussion", "(to be written after reading the "
                                "numbers)\n")
    sz = C.size(False)._replace(trials=cfg.eval_trials, episode_time=cfg.env.episode_time,
                                seeds=len(runs), steps=cfg.total_steps)
    settled = sm["entropy_settled_steps"]
    text = (C.header(f"Learning dynamics of {method} (from its training log)", sz, False,
                     wall, mode="analysis of a finished training's log (nothing retrained)",
                     trains=False)
            + f"\nLog: `{doc['log']}`" + (f", runs `{a.runs}*`" if a.runs else "")
            + f" ({len(runs)} runs, {cfg.num_envs} envs, "
              f"{cfg.total_steps:,} env steps per run, "
              + (f"sigma_H^2 = {cfg.sigma_h2:g}, " if get_method(method).fusion == "fused"
                 else "")
              + f"init alpha {cfg.sac.init_alpha:g}, lr {cfg.sac.lr:g}). The LQR on the same "
              f"evaluation trials, evaluated here: position RMSE "
              + ", ".join(f"{v['position']:.4f}" for v in lqr.values()) + " m, velocity "
              + ", ".join(f"{v['velocity']:.4f}" for v in lqr.values()) + " m/s.\n\n"
            + f"Median entropy within 0.1 of its target ({sm['target_entropy']:g}) from "
            + ("never" if settled is None else
               f"{settled:,.0f} env steps on (median alpha then "
               f"{sm['alpha_when_settled']:.3f})") + ".\n\n"
            + "## Per evaluation (median [min, max] over runs)\n\n" + table(s, a.every)
            + "\n## Per run\n\n" + run_lines(s, sm)
            + "\n## Discussion\n\n" + discussion)
    C.write(a.out_dir, f"{name}.md", text)
    print(f"wrote {md} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
