"""Table III of the paper (ablation of Hybrid LMC's observation) and Fig. 6 (c).

Hybrid LMC without the history of position errors and velocities, without the previous
torques, without both, and with both (the full 15-entry observation), trained on the
velocity task (case 1), evaluated on Tasks 1 (balance) and 2 (velocity), case 1.
All four train batched in one program (the env zeroes each run's dropped entries).

    python experiments/table3_ablation.py [--quick]
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402
from paper_values import TABLE2, TABLE3  # noqa: E402
from table2_benchmark import _save  # noqa: E402

from hybrid_lmc_jax.training import loop  # noqa: E402

ABLATIONS = (("no_history", "W/O history data"), ("no_torques", "W/O LQR torque"),
             ("no_both", "W/O Both"), ("full", "W Both"))
EVAL_TASKS = ("balance", "velocity")


def run(sz, work):
    """All four observations x seeds in ONE program: the env zeroes each run's dropped
    entries (EnvConfig.obs_masks), which a network computes the same as without them."""
    masks = tuple(m for m, _ in ABLATIONS)
    cfg = C.train_config("hybrid_lmc", ("velocity",), sz, obs_masks=masks)
    runs = loop.make_runs(cfg, sz.seeds, masks=masks)
    tr = C.train_group(cfg, runs, os.path.join(work, "hybrid_ablations"))
    mask_id = [masks.index(r.obs_mask) for r in runs]
    cells = C.evaluate_grid(tr.env_config, tr.spec, tr.actor_params, [1.0] * len(runs),
                            EVAL_TASKS, cases=("case1",), trials=sz.trials, mask_id=mask_id)
    results, records = {}, {}
    for mask in masks:
        idx = [i for i, r in enumerate(runs) if r.obs_mask == mask]
        per_seed = cells.rmse[idx, :, 0].mean(axis=2)  # (seeds, tasks, 4)
        results[mask] = {t: {m: {"mean": float(per_seed[:, i, k].mean()),
                                 "std": float(per_seed[:, i, k].std()),
                                 "seeds": per_seed[:, i, k].tolist()}
                             for k, m in enumerate(C.METRICS)}
                         for i, t in enumerate(EVAL_TASKS)}
        results[mask]["lasted"] = float(cells.lasted[idx].mean())
        records[mask] = [r for r in tr.records if r.get("obs_mask") == mask]
    results["lqr"] = lqr_reference(tr.env_config, sz)
    return results, records, tr.train_s, curve_baseline(tr)


def lqr_reference(env_config, sz) -> dict:
    """The LQR alone on the same trials, tasks and case: the baseline of every row."""
    cells = C.evaluate_grid(env_config, None, None, [1.0], EVAL_TASKS, cases=("case1",),
                            trials=sz.trials, lqr_only=True)
    rm = cells.rmse[0, :, 0].mean(axis=1)  # (tasks, metrics)
    return {t: {m: float(rm[i, k]) for k, m in enumerate(C.METRICS)}
            for i, t in enumerate(EVAL_TASKS)}


def table(results) -> str:
    lines = ["| task | Hybrid LMC | position (m) | velocity (m/s) | pitch (rad) |",
             "|---|---|---|---|---|"]
    for i, task in enumerate(EVAL_TASKS):
        paper = [TABLE2[task]["case1"][m][0] for m in C.METRICS]  # the LQR's column
        lines.append(f"| Task {i + 1} ({task}) | LQR alone | " + " | ".join(
            f"{results['lqr'][task][m]:.3f} [{v}]" for m, v in zip(C.METRICS, paper,
                                                                   strict=True)) + " |")
        for mask, label in ABLATIONS:
            r = results[mask][task]
            cells = [f"{C.fmt_cell(np.asarray(r[m]['seeds']), np.asarray([1.0]))} "
                     f"[{TABLE3[task][mask][k]}]" for k, m in enumerate(C.METRICS)]
            lines.append(f"| Task {i + 1} ({task}) | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curve_baseline(tr) -> list[dict]:
    """The LQR on each run's own evaluation trials (``logs.lqr_baseline``), one record
    per run with its ``seed``: the trials the curves were evaluated on (the table's cells
    use other trials)."""
    from hybrid_lmc_jax.training.logs import lqr_baseline

    base = lqr_baseline(tr.program.trainer.config, tr.runs)
    return [{**b, "seed": r.seed} for r, b in zip(tr.runs, base, strict=True)]


def figure(records, baseline=None):
    """Fig. 6 (c): each observation's evaluation return against env steps (mean, min-max
    over seeds) and the LQR's on the same evaluation trials dashed (``baseline``: records
    of :func:`curve_baseline`, averaged over the curves' seeds)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hybrid_lmc_jax.training.curves import draw_baseline

    fig, ax = plt.subplots(figsize=(6.5, 4))
    seeds = set()
    for mask, label in ABLATIONS:
        rs = [r for r in records[mask] if "eval_return" in r]
        seeds |= {r.get("seed") for r in rs}
        steps = sorted({r["env_steps"] for r in rs})
        ys = [[r["eval_return"] for r in rs if r["env_steps"] == s] for s in steps]
        ax.plot(steps, [np.mean(y) for y in ys], label=label)
        ax.fill_between(steps, [np.min(y) for y in ys], [np.max(y) for y in ys], alpha=0.2)
    vals = [b["eval_return"] for b in baseline or () if b.get("seed") in seeds]
    if vals:
        draw_baseline(ax, [{"eval_return": float(np.mean(vals))}], "eval_return")
    ax.set_title("(c) ablation: evaluation return (velocity task)")
    ax.set_xlabel("env steps per run")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot(records, path, baseline=None):
    """:func:`figure` written to ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    fig = figure(records, baseline)
    _save(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    a = C.parse_args(__doc__.splitlines()[0], argv, trains=True)
    sz = C.size_of(a)
    work = a.work_dir or os.path.join(a.out_dir, "runs", "table3")
    t0 = time.monotonic()
    results, records, train_s, baseline = run(sz, work)
    os.makedirs(a.out_dir, exist_ok=True)
    plot(records, os.path.join(a.out_dir, "fig6c_ablation_curves.png"), baseline)
    wall = time.monotonic() - t0
    md = os.path.join(a.out_dir, "table3_ablation.md")
    full = results["full"]["velocity"]["position"]["mean"]
    worse = [label for mask, label in ABLATIONS[:3]
             if results[mask]["velocity"]["position"]["mean"] > full]
    lqr = results["lqr"]["velocity"]["position"]
    summary = (f"Task 2 position RMSE with the full observation: {full:.3f} m "
               f"({1 - full / lqr:+.0%} against the LQR's {lqr:.3f} m on the same trials; "
               f"positive = better); ablations worse than it: {', '.join(worse) or 'none'} "
               f"(the paper: all three).\n")
    text = "\n".join([
        C.header("Table III: ablation of Hybrid LMC's observation", sz, a.quick, wall,
                 train_s),
        "Cells: ours (mean ± std over seeds) [the paper's value; the LQR's from its Table "
        "II]. Trained on the velocity task, case 1; evaluated on case 1.\n",
        table(results) + "\n",
        "## Summary\n\n" + summary, "Figure: fig6c_ablation_curves.png (Fig. 6 c; "
        "dashed: the LQR on the curves' evaluation trials).\n",
        "## Discussion\n\n" + C.keep_section(md, "Discussion", "(to be written)\n")])
    C.write(a.out_dir, "table3_ablation.md", text)
    C.write(a.out_dir, "table3_ablation.json", json.dumps(
        {"results": results, "wall_s": wall, "quick": a.quick}, indent=1) + "\n")
    print(f"wrote {md} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
