"""Table II of the paper (locomotion benchmark), Fig. 5 (tracking) and Fig. 6 (a, b)
(learning curves).

All seven methods, S seeds each (5 at full size). Hybrid LMC is trained on velocity
profiles only; the other methods on each task, as the paper did; all on case 1. Each is
evaluated on the three tasks x three cases (Hybrid LMC on all three tasks; the others on
the task they were trained on), 5 trials per cell. Cells: position / velocity / pitch RMSE,
mean +- std over seeds, and for runs that fell the mean fraction of the episode lasted.

Methods that act and learn alike share one batched program (sac + sac_lqr, ddpg +
ddpg_lqr: the LQR in the loop and the task are per-run data); bcf and hybrid_lmc (the
same learner, M = 10) are two programs, so that each group's training fits one 10-minute
GPU call (15 x 1M bcf env steps alone take ~7 min on an H100). Four compilations in all.
Each group's evaluation (and the LQR's, first) runs on a background thread beside the
next group's training (common.Background), so the host compiles one while the device
runs the other; the cells are the same as evaluating after each training.

    python experiments/table2_benchmark.py            # full size (GPU)
    python experiments/table2_benchmark.py --quick    # minutes on a CPU (a smoke run)

Every group's evaluated cells, curves and training seconds are saved to
OUT/table2_groups/<group>.npz; ``--groups`` trains only some groups and loads the others
from there, so the table can be made by several short GPU jobs (one group each; the
last one writes the table):

    python experiments/table2_benchmark.py --groups hybrid_lmc --export-hybrid best.npz
    python experiments/table2_benchmark.py --groups bcf
    python experiments/table2_benchmark.py --groups sac
    python experiments/table2_benchmark.py --groups ddpg    # writes the table

A saved evaluation is also what an invocation run again uses: a group whose finished
training it reuses from the work dir, with the same selected parameters (their key,
with the commit's, is in the group file), and the LQR with the same env and size, are loaded
instead of evaluated again; the JSON's ``evaluations_loaded`` names them.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402
from paper_values import METHOD_ORDER, TABLE2  # noqa: E402
from table2_store import (  # noqa: E402
    done,
    evaluation_key,
    load_group,
    save_group,
    saved_evaluation,
)

from hybrid_lmc_jax.fileio import atomic_write_bytes  # noqa: E402
from hybrid_lmc_jax.training import loop  # noqa: E402

NAMES = {"lqr": "LQR", "ddpg": "DDPG", "sac": "SAC", "ddpg_lqr": "DDPG+LQR",
         "sac_lqr": "SAC+LQR", "bcf": "BCF", "hybrid_lmc": "Hybrid LMC"}
GROUPS = (  # (program method, [(method, training tasks)])
    ("sac", [("sac", C.TASKS), ("sac_lqr", C.TASKS)]),
    ("ddpg", [("ddpg", C.TASKS), ("ddpg_lqr", C.TASKS)]),
    ("bcf", [("bcf", C.TASKS)]),  # apart from hybrid_lmc: 15 M = 10 runs take one GPU call
    ("hybrid_lmc", [("hybrid_lmc", ("velocity",))]),
)


GROUP_NAMES = tuple(g for g, _ in GROUPS)


def group_runs(prog_method: str, members, sz):
    cfg = C.train_config(prog_method, C.TASKS, sz)
    return cfg, [r for m, tasks in members for r in loop.make_runs(cfg, sz.seeds, tasks=tasks,
                                                                   methods=(m,))]


def _evaluate_group(tr, runs, sz, store, name, quick):
    """(cells, records, training seconds) of a trained group, saved to ``store``."""
    lqr_on = [float(r.method in ("sac_lqr", "ddpg_lqr", "hybrid_lmc")) for r in runs]
    cells = C.evaluate_grid(tr.env_config, tr.spec, tr.actor_params, lqr_on, C.TASKS,
                            trials=sz.trials)
    if store:
        save_group(store, name, sz, quick, runs, cells, tr.records, tr.train_s,
                   evaluation_key(tr.actor_params))
    return cells, tr.records, tr.train_s


def _lqr_cells(env_config, sz, store=None, quick=False, key=None):
    """(the LQR's cells, [], 0), as a group's; saved to ``store`` as lqr.npz with ``key``
    (its env config's evaluation_key)."""
    cells = C.evaluate_grid(env_config, None, np.zeros((1,)), [1.0], C.TASKS,
                            trials=sz.trials, lqr_only=True)
    if store:
        save_group(store, "lqr", sz, quick, [], cells, [], 0.0, key)
    return cells, [], 0.0


def _prefetch_next(pre, todo: list, i: int, groups, work: str):
    """On ``pre`` (a Background), start compiling the init and chunk of the first group
    after ``todo[i]`` that trains here and has no finished training of the same config in
    ``work`` (loop.prefetch_training); its Future, or None."""
    for prog_method, cfg, runs in todo[i + 1:]:
        if prog_method not in groups:
            continue
        if C.reusable(os.path.join(work, prog_method), cfg, runs):
            return None  # reused: nothing to compile for its chunks
        return pre.submit(loop.prefetch_training, cfg, runs)
    return None


def train_and_evaluate(sz, work, groups=GROUP_NAMES, store=None, quick=False,
                       compile_next=True):
    """{method: {"train_task": [...], "cells": Cells (policy, task, case, trial)}}, the
    curves, the trainings' seconds over all invocations, the groups neither trained
    here nor found in ``store``, and the groups whose checkpointed training in ``work``
    was resumed or reused (their training time is not in this invocation's wall clock).
    The groups in ``groups`` are trained (or their finished training in ``work`` reused)
    and evaluated, and saved to ``store``; the others are loaded from ``store``. The
    evaluations (the LQR's first) run on a background thread, each beside the next
    group's training; the cells are those of evaluating after every training. A finished
    training reused from ``work`` whose evaluation of the same parameters is in ``store``
    (and the LQR's of the same env) is loaded, not evaluated again: those are the last
    list returned. ``compile_next``: while a group trains, the next one's init and chunk
    compile in the background (loop.prefetch_training)."""
    groups_done, resumed, missing, loaded = {}, [], [], []
    with C.Background() as bg, C.Background() as pre:  # evaluations; the next compiles
        env = C.train_config("sac", C.TASKS, sz).env
        env_key = evaluation_key(repr(env))
        lqr = saved_evaluation(store, "lqr", sz, quick, [], env_key)
        loaded += ["lqr"] if lqr else []
        lqr = lqr or bg.submit(_lqr_cells, env, sz, store, quick, env_key)
        todo = [(pm, *group_runs(pm, members, sz)) for pm, members in GROUPS]
        pending = None
        for i, (prog_method, cfg, runs) in enumerate(todo):
            if prog_method in groups:
                if pending is not None:  # its program is built: the loop finds its compiles
                    pending.result()
                pending = _prefetch_next(pre, todo, i, groups, work) if compile_next else None
                tr = C.train_group(cfg, runs, os.path.join(work, prog_method))
                resumed += [prog_method] if tr.resumed else []
                got = tr.resumed and saved_evaluation(store, prog_method, sz, quick, runs,
                                                       evaluation_key(tr.actor_params))
                loaded += [prog_method] if got else []
                groups_done[prog_method] = runs, tr, got or bg.submit(
                    _evaluate_group, tr, runs, sz, store, prog_method, quick)
            elif store and (got := load_group(store, prog_method, sz, quick, runs)):
                groups_done[prog_method] = runs, None, done(got)
            else:
                missing.append(prog_method)
        out, records, train_s = _assemble(groups_done)
        out["lqr"] = {"idx": [0], "train_task": [None], "cells": lqr.result()[0]}
    return out, records, train_s, missing, resumed, loaded


def _assemble(groups_done: dict):
    """``out`` of :func:`train_and_evaluate` (less the LQR), its curves and seconds, from
    {group: (runs, Trained or None, Future of (cells, records, seconds))}."""
    out, records, train_s = {}, [], 0.0
    for runs, tr, got in groups_done.values():
        cells, recs, secs = got.result()
        records += recs
        train_s += secs
        for i, r in enumerate(runs):
            d = out.setdefault(r.method, {"idx": [], "train_task": [], "cells": cells,
                                          "trained": tr, "runs": []})
            d["idx"].append(i)
            d["train_task"].append(r.task)
            d["runs"].append(r)
    return out, records, train_s


def cell_values(res, method, task, case):
    """(rmse (seeds, trials, 4), lasted (seeds, trials)) of ``method`` in one cell."""
    d = res[method]
    ti, ci = C.TASKS.index(task), C.CASE_NAMES.index(case)
    idx = [i for i, t in zip(d["idx"], d["train_task"], strict=True) if t in (None, task)
           or method == "hybrid_lmc"]
    return d["cells"].rmse[idx, ti, ci], d["cells"].lasted[idx, ti, ci]


def summarize(res) -> dict:
    table = {}
    for task in C.TASKS:
        for case in C.CASE_NAMES:
            for method in METHOD_ORDER:
                rmse, lasted = cell_values(res, method, task, case)
                per_seed = rmse.mean(axis=1)  # mean over the trials, per seed
                for k, metric in enumerate(C.METRICS):
                    table.setdefault(task, {}).setdefault(case, {}).setdefault(metric, {})[
                        method] = {"mean": float(per_seed[:, k].mean()),
                                   "std": float(per_seed[:, k].std()),
                                   "seeds": per_seed[:, k].tolist(),
                                   "lasted": float(lasted.mean()),
                                   "fell_trials": int((lasted < 0.999).sum())}
    return table


def markdown_table(table, task) -> str:
    head = "| case | metric | " + " | ".join(NAMES[m] for m in METHOD_ORDER) + " |"
    lines = [head, "|" + "---|" * (len(METHOD_ORDER) + 2)]
    for case in C.CASE_NAMES:
        for k, metric in enumerate(C.METRICS):
            cells = []
            for j, m in enumerate(METHOD_ORDER):
                v = table[task][case][metric][m]
                ours = C.fmt_cell(np.asarray(v["seeds"]), np.asarray([v["lasted"]]))
                cells.append(f"{ours} [{TABLE2[task][case][metric][j]}]")
            unit = ("m", "m/s", "rad")[k]
            lines.append(f"| {case} | {metric} ({unit}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def position_cuts(table) -> dict:
    """Hybrid LMC's position-RMSE cut against the LQR, per task and case."""
    return {t: {c: 1.0 - table[t][c]["position"]["hybrid_lmc"]["mean"]
                / table[t][c]["position"]["lqr"]["mean"] for c in C.CASE_NAMES}
            for t in C.TASKS}


def best_method(cell: dict) -> str:
    """The method of lowest mean RMSE in ``cell`` ({method: {"mean", "fell_trials"}}),
    methods without fallen trials first."""
    return min(METHOD_ORDER, key=lambda m: (cell[m]["fell_trials"] > 0, cell[m]["mean"]))


def facts(table) -> str:
    cuts = position_cuts(table)
    lines = ["Hybrid LMC's position-RMSE cut against the LQR (paper: 48 % on average; our "
             "goal: at least 40 % on every case of Tasks 2 and 3):", ""]
    for t in C.TASKS:
        lines.append(f"- {t}: " + ", ".join(f"{c} {100 * cuts[t][c]:+.0f} %"
                                             for c in C.CASE_NAMES))
    goal = all(cuts[t][c] >= 0.40 for t in ("velocity", "position") for c in C.CASE_NAMES)
    avg = float(np.mean([cuts[t][c] for t in C.TASKS for c in C.CASE_NAMES]))
    lines += ["", f"Average cut over the 9 cells: {100 * avg:.0f} % (paper 48 %). Goal of "
              f">= 40 % on every case of Tasks 2 and 3: {'MET' if goal else 'MISSED'}."]
    best = []
    for t in C.TASKS:
        for c in C.CASE_NAMES:
            best.append(f"{t}/{c}: {NAMES[best_method(table[t][c]['position'])]}")
    lines += ["", "Lowest position RMSE per cell (a method with fallen trials ranks after "
              "every method without; its RMSE covers only the ticks before the fall): "
              + "; ".join(best) + "."]
    return "\n".join(lines) + "\n"


def plot_tracking(res, path, dt):
    """Fig. 5: position and pitch tracking of every method, case 1, first trial."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 7), sharex=True)
    ci = C.CASE_NAMES.index("case1")
    for ti, task in enumerate(C.TASKS):
        for m in METHOD_ORDER:
            d = res[m]
            pick = [i for i, t in zip(d["idx"], d["train_task"], strict=True)
                    if t in (None, task) or m == "hybrid_lmc"]
            col = ti * len(C.CASE_NAMES) + ci
            traj = d["cells"].traj
            x, th = traj["x"][pick[0], :, col], traj["theta"][pick[0], :, col]
            t = np.arange(x.shape[0]) * dt
            axes[0, ti].plot(t, x, label=NAMES[m], lw=1)
            axes[1, ti].plot(t, th, lw=1)
        xd = res["lqr"]["cells"].traj["x_des"][0, :, ti * len(C.CASE_NAMES) + ci]
        axes[0, ti].plot(t, xd, "k--", lw=1.5, label="desired")
        axes[0, ti].set_title(f"Task {ti + 1} ({task}), case 1")
        axes[1, ti].set_xlabel("time (s)")
    axes[0, 0].set_ylabel("position x_w (m)")
    axes[1, 0].set_ylabel("pitch (rad)")
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    _save(fig, path)


def lqr_curve_baseline(sz, tasks=("velocity", "balance")) -> list[dict]:
    """The LQR on the trainings' own evaluation trials (``logs.lqr_baseline``: the eval
    keys of each seed, the run's task and case), one record per (task, seed) with its
    ``task`` and ``seed``: the trials every method's curve of that task and seed was
    evaluated on (the table's cells use other trials). No training: the runs only name
    the trials."""
    from hybrid_lmc_jax.training.logs import lqr_baseline

    cfg = C.train_config("sac", C.TASKS, sz)
    runs = loop.make_runs(cfg, sz.seeds, tasks=tuple(tasks), methods=("sac",))
    base = lqr_baseline(cfg, runs)
    return [{**b, "task": r.task, "seed": r.seed} for r, b in zip(runs, base, strict=True)]


def baseline_mean(baseline, y: str, seeds, **match) -> list[dict]:
    """One record: the mean of ``y`` over the baseline records of ``seeds`` that match
    ``match`` (the curves' mean is over the same seeds); [] when none has it."""
    vals = [b[y] for b in baseline or () if b.get("seed") in seeds
            and all(b.get(k) == v for k, v in match.items()) and y in b]
    return [{y: float(np.mean(vals))}] if vals else []


def curves_figure(records, task_names=("velocity", "balance"), baseline=None):
    """Fig. 6 (a, b): evaluation return against env steps, mean and spread over seeds, and
    the LQR's return on the same evaluation trials dashed (``baseline``: records of
    :func:`lqr_curve_baseline`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hybrid_lmc_jax.training.curves import draw_baseline

    fig, axes = plt.subplots(1, len(task_names), figsize=(6 * len(task_names), 4))
    for ax, task, tag in zip(np.atleast_1d(axes), task_names, "ab", strict=False):
        seeds = set()
        for m in METHOD_ORDER[1:]:
            rs = [r for r in records if r.get("method") == m and r.get("task") == task
                  and "eval_return" in r]
            if not rs:
                continue
            seeds |= {r.get("seed") for r in rs}
            steps = sorted({r["env_steps"] for r in rs})
            ys = np.array([[r["eval_return"] for r in rs if r["env_steps"] == s] for s in steps],
                          dtype=object)
            mean = np.array([np.mean(y) for y in ys])
            lo = np.array([np.min(y) for y in ys])
            hi = np.array([np.max(y) for y in ys])
            ax.plot(steps, mean, label=NAMES[m])
            ax.fill_between(steps, lo, hi, alpha=0.2)
        draw_baseline(ax, baseline_mean(baseline, "eval_return", seeds, task=task),
                      "eval_return")
        ax.set_title(f"({tag}) {task}: evaluation return")
        ax.set_xlabel("env steps per run")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_curves(records, path, task_names=("velocity", "balance"), baseline=None):
    """:func:`curves_figure` written to ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    fig = curves_figure(records, task_names, baseline)
    _save(fig, path)
    plt.close(fig)


def _save(fig, path):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())


def export_best_hybrid(res, path) -> str:
    """Export the Hybrid LMC seed that lasted longest (mean over the 9 cells), and of
    those the one with the lowest mean position RMSE."""
    from hybrid_lmc_jax.export import export_policy
    from hybrid_lmc_jax.run_train import run_spec_and_env
    from hybrid_lmc_jax.training.configio import to_dict

    d = res["hybrid_lmc"]
    score = d["cells"].rmse[d["idx"]][..., 0].mean(axis=(1, 2, 3))
    lasted = d["cells"].lasted[d["idx"]].mean(axis=(1, 2, 3))
    best = int(np.lexsort((score, -lasted))[0])  # longest lasted first, then lowest RMSE
    i, run, tr = d["idx"][best], d["runs"][best], d["trained"]
    params = jax.tree_util.tree_map(lambda x: x[i], tr.actor_params)
    spec, env_cfg, params = run_spec_and_env(tr.program.trainer, run, params)
    info = {**to_dict(tr.program.trainer.config), "run": run._asdict(),
            "selected": "best evaluation during training (selection.keep_best)",
            "selected_by": "longest mean fraction lasted, then lowest mean position RMSE, "
                           "over Table II's 9 cells",
            "mean_position_rmse": float(score[best])}
    return export_policy(path, spec, params, env_cfg, info)


DEFAULT_DISCUSSION = ("(Written after reading the numbers; kept when the script reruns.)\n")


def parse_groups(text: str) -> tuple[str, ...]:
    groups = tuple(g.strip() for g in text.split(",") if g.strip())
    bad = [g for g in groups if g not in GROUP_NAMES]
    if bad or not groups:
        raise ValueError(f"--groups: unknown group {', '.join(bad) or '(none given)'}; "
                         f"choose from {','.join(GROUP_NAMES)}")
    return groups


def main(argv=None) -> int:
    a = C.parse_args(__doc__.splitlines()[0], argv, extra=[
        ("--export-hybrid", dict(default=None, metavar="NPZ",
                                 help="export the best Hybrid LMC seed's policy here")),
        ("--compile-next", dict(action=argparse.BooleanOptionalAction, default=None,
                                help="compile the next group's programs while one trains "
                                     "(default: on an accelerator, whose host cores are "
                                     "idle meanwhile; off on a CPU backend, where they "
                                     "train)")),
        ("--groups", dict(default=",".join(GROUP_NAMES), metavar="LIST",
                          help="programs to train and evaluate here (default: all); the "
                               "others are loaded from OUT/table2_groups/, where every "
                               "group is saved: one GPU job per group, then the table"))],
        trains=True)
    try:
        groups = parse_groups(a.groups)
    except ValueError as e:
        print(f"table2: {e}", file=sys.stderr)
        return 2
    if a.export_hybrid and "hybrid_lmc" not in groups:
        print("table2: --export-hybrid needs the hybrid_lmc group in --groups", file=sys.stderr)
        return 2
    sz = C.size_of(a)
    work = a.work_dir or os.path.join(a.out_dir, "runs", "table2")
    store = os.path.join(a.out_dir, "table2_groups")
    t0 = time.monotonic()
    compile_next = (jax.default_backend() != "cpu" if a.compile_next is None
                    else a.compile_next)
    res, records, train_s, missing, resumed, loaded = train_and_evaluate(
        sz, work, groups, store, a.quick, compile_next=compile_next)
    if a.export_hybrid:
        print(f"wrote {export_best_hybrid(res, a.export_hybrid)}")
    if missing:
        print(f"table2: groups {', '.join(groups)} saved in {store}; the table needs "
              f"{', '.join(missing)} too (run again with --groups {','.join(missing)})")
        return 0
    table = summarize(res)
    dt = res["lqr"]["cells"].dt
    os.makedirs(a.out_dir, exist_ok=True)
    plot_tracking(res, os.path.join(a.out_dir, "fig5_tracking.png"), dt)
    plot_curves(records, os.path.join(a.out_dir, "fig6ab_learning_curves.png"),
                baseline=lqr_curve_baseline(sz))
    wall = time.monotonic() - t0
    md_path = os.path.join(a.out_dir, "table2_benchmark.md")
    discussion = C.keep_section(md_path, "Discussion", DEFAULT_DISCUSSION)
    parts = [C.header("Table II: locomotion benchmark", sz, a.quick, wall, train_s),
             "Cells: ours (mean ± std over seeds of the per-seed mean over trials; the "
             "fraction of the episode lasted in parentheses where trials fell) and "
             "[the paper's value]. Hybrid LMC is trained on Task 2 (velocity) only; the "
             "other methods on the task of the table. All trained on case 1.\n"]
    if set(groups) != set(GROUP_NAMES):
        parts.append(f"Groups trained in this invocation: {', '.join(groups)}; the others "
                     f"were loaded from table2_groups/ (trained by earlier invocations; "
                     f"their training seconds are in the header's total).\n")
    if resumed:
        parts.append(f"Trainings resumed from the checkpoints of an earlier invocation: "
                     f"{', '.join(resumed)} (this invocation's wall clock leaves out their "
                     f"training; the header's chunk total has it).\n")
    if loaded:
        parts.append(f"Evaluations loaded from table2_groups/ (the same parameters, env and "
                     f"size, evaluated by an earlier invocation): {', '.join(loaded)}.\n")
    for i, task in enumerate(C.TASKS):
        parts.append(f"## Task {i + 1}: {task}\n\n{markdown_table(table, task)}\n")
    parts += ["## Summary\n\n" + facts(table),
              "Figures: fig5_tracking.png (Fig. 5), fig6ab_learning_curves.png (Fig. 6 a, b; "
              "dashed: the LQR on the curves' evaluation trials).\n",
              "## Discussion\n\n" + discussion]
    C.write(a.out_dir, "table2_benchmark.md", "\n".join(parts))
    C.write(a.out_dir, "table2_benchmark.json", json.dumps(
        {"table": table, "position_cut_vs_lqr": position_cuts(table), "wall_s": wall,
         "train_s": train_s, "groups_here": list(groups),
         "groups_resumed": resumed, "evaluations_loaded": loaded,
         "compile_next": compile_next, "plant": C.EnvConfig().plant,
         "sim_options": dict(sz.sim),
         "seeds": sz.seeds, "steps": sz.steps, "trials": sz.trials, "quick": a.quick,
         "measured": C.provenance()},
        indent=1) + "\n")
    print(f"wrote {md_path} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
