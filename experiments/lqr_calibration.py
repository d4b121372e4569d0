"""Identification of the ``satyrr`` plant against the paper's LQR column (no training).

    python experiments/lqr_calibration.py [--trials 5] [--seed 0] [--no-variants]

What is fitted on what (everything else is held out and compared with the paper):

1. the torso's horizontal CoM offset ``torso_com_x`` (the one plant number fitted) on ONE
   cell, Table II's Task 1 case 1 (position, velocity and pitch RMSE of the LQR): a grid
   of offsets, all in one batched rollout, then a finer grid around the best; the
   objective is the sum of squared log ratios ours / paper over the cell's 3 metrics;
2. one amplitude scale per task for Task 2 (the velocity profile's peak-speed range) and
   Task 3 (the position profile's distance range), on the LQR's velocity cells of that
   task (3 cases each, marked fitted in the table); durations are kept.

Held out: the other 18 cells of Table II's LQR column and Table IV's LQR column (the
paper's three other gains x 3 metrics on Task 2 case 1; its fourth row, the paper's own
gain, is Table II's Task 2 case 1 cell). Goal (the plant issue): >= 80 % of the
held-out cells within +-25 % of the paper, and Table IV's ordering of the four gains by
position RMSE as the paper's.

The shipped values (``robot.params.PLANT_TORSO_COM_X["satyrr"]``, the Task defaults in
``envs.references``) are what the held-out cells are evaluated with; the fit is rerun and
reported beside them, and a difference beyond the fit's resolution is flagged.

Variants (``--no-variants`` skips them): the same identification on other readings of
the robot (the legs' mass in their links instead of at the hip; Table II's CoM shift
along the torso's lateral axis; the ``wip`` plant with a torso offset), each with its
own fitted offset, to show what the design choices do.

Writes experiments/results/lqr_calibration.{md,json,png}.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402
from paper_values import TABLE2, TABLE4  # noqa: E402

from hybrid_lmc_jax.control.lqr import PAPER_K  # noqa: E402
from hybrid_lmc_jax.envs import EnvConfig, SatyrrEnv  # noqa: E402
from hybrid_lmc_jax.envs.references import PositionParams, VelocityParams  # noqa: E402
from hybrid_lmc_jax.evaluation.evaluate import reset_keys, trial_keys  # noqa: E402
from hybrid_lmc_jax.evaluation.metrics import finalize  # noqa: E402
from hybrid_lmc_jax.evaluation.rollout import lqr_policy, make_rollout  # noqa: E402
from hybrid_lmc_jax.robot import PhysicalParams, SimOptions, get_case  # noqa: E402
from hybrid_lmc_jax.robot import params as P  # noqa: E402

TASKS = C.TASKS
CASES = C.CASE_NAMES
METRICS = C.METRICS
TABLE4_GAINS = tuple(TABLE4)  # the paper's three other gains
TOLERANCE = 0.25
# The cells the two readings were chosen on (the CoM's reading, which the issue asks the
# calibration to decide, and the leg servos' stiffness, a design choice): case 3's, the
# heavy, low torso that both act on. Held out from the fit, but not blind to the choices;
# the report counts the cells without them separately.
CHOICE_CASES = ("case3",)
BATCH = 120  # robots per rollout call (one compilation per plant; little padding)
COARSE = np.round(np.arange(-0.02, 0.0376, 0.0025), 6)  # 24 offsets: one call
FINE_HALF, FINE_STEP = 0.0025, 0.00025
SCALES = np.round(np.arange(0.2, 1.61, 0.1), 3)
SCALE_FINE_HALF, SCALE_FINE_STEP = 0.05, 0.01
VARIANTS = {
    "the plant before: CoM along the torso's vertical axis, servos kp 400 / kv 12":
        SimOptions(case_com_axis="z", leg_kp=400.0, leg_kv=12.0),
    "CoM along the ray, servos kp 400 / kv 12": SimOptions(leg_kp=400.0, leg_kv=12.0),
    "CoM along the torso's vertical axis, servos kp 1,200 / kv 12": SimOptions(case_com_axis="z"),
    "CoM along the ray, servos kp 1,200 / kv 21 (the same damping ratio as 400 / 12)":
        SimOptions(leg_kv=21.0),
    "legs' mass in their links (no actuators at the hip)": SimOptions(leg_actuator_mass=0.0),
    "Table II's CoM along the torso's lateral axis": SimOptions(case_com_axis="y"),
    "wip plant (eq. (1)'s pendulum) with a torso offset": SimOptions(plant="wip"),
}


class Row(NamedTuple):
    """One evaluation cell: task, physical case, LQR gain, reference amplitude scale."""

    task: str
    params: PhysicalParams
    gain: tuple = PAPER_K
    scale: float = 1.0


def paper_value(text: str) -> float:
    return float(str(text).split()[0])


def paper_cells() -> dict:
    """{(task, case, metric): paper LQR value} of Table II and {(gain, metric): value} of
    Table IV's LQR column."""
    t2 = {(t, c, m): paper_value(TABLE2[t][c][m][0]) for t in TASKS for c in CASES
          for m in METRICS}
    t4 = {(g, m): paper_value(TABLE4[g][m][0]) for g in TABLE4_GAINS for m in METRICS}
    return {"table2": t2, "table4": t4}


class Runner:
    """The LQR on one plant, every task, as one compiled batched rollout of BATCH robots
    (cells are packed ``trials`` robots each; a short call is padded)."""

    def __init__(self, sim: SimOptions, trials: int, seed: int):
        self.sim, self.trials = sim, trials
        cfg = EnvConfig(task=TASKS[0], tasks=TASKS, sim=sim, lqr_in_loop=True)
        self.env = env = SatyrrEnv(cfg)
        run = make_rollout(env, lqr_policy)
        self.keys = trial_keys(seed, trials)
        self.refs = jax.vmap(lambda k: env.sample_refs(reset_keys(k)[0]))(self.keys)
        self.fn = jax.jit(lambda keys, phys, refs, gains, tid:
                          run(None, keys, phys, refs, gains, tid)[0])

    def _scaled(self, scale: np.ndarray):
        """The trials' reference draws with the velocity / position amplitude scaled."""
        out = []
        for ref in self.refs:  # one draw per task of the env, each (trials,)
            tile = jax.tree_util.tree_map(lambda a: jnp.tile(a, len(scale) // self.trials), ref)
            s = jnp.asarray(scale, jnp.float32)
            if isinstance(tile, VelocityParams):
                tile = tile._replace(speed=tile.speed * s)
            elif isinstance(tile, PositionParams):
                tile = tile._replace(distance=tile.distance * s)
            out.append(tile)
        return tuple(out)

    def cells(self, rows: list[Row]) -> list[dict]:
        """Mean over trials of each row: {"position", "velocity", "pitch", "fell", "lasted"}."""
        per = BATCH // self.trials
        out = []
        for i in range(0, len(rows), per):
            out += self._call(rows[i:i + per], per)
        return out

    def _call(self, rows: list[Row], per: int) -> list[dict]:
        n, t = len(rows), self.trials
        padded = rows + [rows[0]] * (per - n)
        phys = P.as_batch([r.params for r in padded for _ in range(t)])
        gains = jnp.asarray(np.repeat([r.gain for r in padded], t, axis=0), jnp.float32)
        tid = jnp.asarray(np.repeat([TASKS.index(r.task) for r in padded], t), jnp.int32)
        scale = np.repeat([r.scale for r in padded], t).astype(np.float32)
        keys = jnp.tile(self.keys, (per, 1))
        acc = self.fn(keys, phys, self._scaled(scale), gains, tid)
        tm = finalize(jax.device_get(acc), self.env.episode_steps)
        rmse = np.asarray(tm.rmse).reshape(per, t, -1)[:n].mean(axis=1)
        fell = np.asarray(tm.fell).reshape(per, t)[:n].mean(axis=1)
        lasted = np.asarray(tm.lasted).reshape(per, t)[:n].mean(axis=1)
        return [{"position": float(r[0]), "velocity": float(r[1]), "pitch": float(r[2]),
                 "fell": float(f), "lasted": float(la)} for r, f, la in zip(rmse, fell, lasted,
                                                                          strict=True)]


def log_loss(ours: list[float], paper: list[float]) -> float:
    o, p = np.maximum(np.asarray(ours), 1e-9), np.asarray(paper)
    return float(np.sum(np.log(o / p) ** 2))


def _grid_min(values, losses) -> float:
    return float(values[int(np.argmin(losses))])


def fit_offset(runner: Runner, paper: dict) -> dict:
    """torso_com_x on Table II's Task 1 case 1 (coarse grid, then fine)."""
    target = [paper["table2"][("balance", "case1", m)] for m in METRICS]
    base = get_case("case1", runner.sim.plant)
    trace = []

    def losses(values):
        rows = [Row("balance", dataclasses.replace(base, torso_com_x=float(x))) for x in values]
        res = runner.cells(rows)
        ls = [log_loss([r[m] for m in METRICS], target) for r in res]
        trace.extend({"torso_com_x": float(x), **r, "loss": v}
                     for x, r, v in zip(values, res, ls, strict=True))
        return ls

    best = _grid_min(COARSE, losses(COARSE))
    fine = np.round(np.arange(best - FINE_HALF, best + FINE_HALF + 1e-9, FINE_STEP), 6)
    fine = fine[(fine >= P.RANGES["torso_com_x"].lo) & (fine <= P.RANGES["torso_com_x"].hi)]
    best = _grid_min(fine, losses(fine))
    return {"torso_com_x": best, "resolution": FINE_STEP, "trace": trace}


def fit_scales(runner: Runner, paper: dict, params_of) -> dict:
    """The amplitude scale of Tasks 2 and 3 on their LQR velocity cells (3 cases each)."""
    out = {}
    for task in ("velocity", "position"):
        target = [paper["table2"][(task, c, "velocity")] for c in CASES]

        def losses(values, task=task, target=target):
            rows = [Row(task, params_of(c), PAPER_K, float(s)) for s in values for c in CASES]
            res = runner.cells(rows)
            return [log_loss([res[3 * i + k]["velocity"] for k in range(3)], target)
                    for i in range(len(values))]

        best = _grid_min(SCALES, losses(SCALES))
        fine = np.round(np.arange(best - SCALE_FINE_HALF, best + SCALE_FINE_HALF + 1e-9,
                                  SCALE_FINE_STEP), 4)
        fine = fine[fine > 0]
        out[task] = _grid_min(fine, losses(fine))
    return out


def all_cells(runner: Runner, params_of) -> dict:
    """Every LQR cell of Table II and Table IV on this plant, shipped references."""
    rows = [Row(t, params_of(c)) for t in TASKS for c in CASES]
    rows += [Row("velocity", params_of("case1"), tuple(float(x) for x in g))
             for g in TABLE4_GAINS]
    res = runner.cells(rows)
    t2 = {(t, c): res[3 * i + j] for i, t in enumerate(TASKS) for j, c in enumerate(CASES)}
    t4 = {g: res[9 + k] for k, g in enumerate(TABLE4_GAINS)}
    return {"table2": t2, "table4": t4}


def role(task: str, case: str, metric: str) -> str:
    if (task, case) == ("balance", "case1"):
        return "fitted (torso_com_x)"
    if task in ("velocity", "position") and metric == "velocity":
        return "fitted (reference amplitude)"
    return "held out"


def score(cells: dict, paper: dict) -> dict:
    """Per-cell ratios, the held-out fraction within +-25 % and Table IV's ordering."""
    rows = []
    for t in TASKS:
        for c in CASES:
            for m in METRICS:
                ours, pap = cells["table2"][(t, c)][m], paper["table2"][(t, c, m)]
                rows.append({"table": "II", "task": t, "case": c, "metric": m, "ours": ours,
                             "paper": pap, "ratio": ours / pap, "role": role(t, c, m),
                             "fell": cells["table2"][(t, c)]["fell"]})
    for g in TABLE4_GAINS:
        for m in METRICS:
            ours, pap = cells["table4"][g][m], paper["table4"][(g, m)]
            rows.append({"table": "IV", "task": "velocity", "case": "case1", "gain": list(g),
                         "metric": m, "ours": ours, "paper": pap, "ratio": ours / pap,
                         "role": "held out", "fell": cells["table4"][g]["fell"]})
    held = [r for r in rows if r["role"] == "held out"]
    within = [r for r in held if abs(r["ratio"] - 1.0) <= TOLERANCE]
    blind = [r for r in held if r["case"] not in CHOICE_CASES]
    blind_within = [r for r in blind if abs(r["ratio"] - 1.0) <= TOLERANCE]
    order = ordering(cells, paper)
    return {"rows": rows, "held_out": len(held), "within": len(within),
            "fraction": len(within) / len(held), "ordering": order,
            "blind_held_out": len(blind), "blind_within": len(blind_within)}


def ordering(cells: dict, paper: dict) -> dict:
    """The four gains of Table IV (the paper's own gain from Table II's Task 2 case 1)
    ranked by each metric, ours and the paper's."""
    gains = [PAPER_K] + list(TABLE4_GAINS)
    out = {}
    for m in METRICS:
        ours = [cells["table2"][("velocity", "case1")][m]] + [cells["table4"][g][m]
                                                               for g in TABLE4_GAINS]
        pap = [paper["table2"][("velocity", "case1", m)]] + [paper["table4"][(g, m)]
                                                              for g in TABLE4_GAINS]
        rank = lambda v: [list(map(int, gains[i])) for i in np.argsort(v, kind="stable")]  # noqa: E731
        out[m] = {"ours": rank(ours), "paper": rank(pap), "same": rank(ours) == rank(pap)}
    return out


def identify(sim: SimOptions, trials: int, seed: int, paper: dict, log=print,
             scales: bool = False) -> dict:
    """Fit torso_com_x (and with ``scales`` the reference amplitudes) on one plant, then
    every cell with the shipped values and, for a variant, its own fitted offset."""
    runner = Runner(sim, trials, seed)
    t0 = time.monotonic()
    fit = fit_offset(runner, paper)
    log(f"  torso_com_x fitted: {fit['torso_com_x']:+.5f} m ({time.monotonic() - t0:.0f} s)")
    shipped = P.plant_torso_com_x(sim.plant)
    use = shipped if sim == SimOptions() else fit["torso_com_x"]

    def params_of(case):
        return dataclasses.replace(get_case(case, sim.plant), torso_com_x=use)

    out = {"fit": fit, "shipped_torso_com_x": shipped, "used_torso_com_x": use}
    if scales:
        out["scales"] = fit_scales(runner, paper, params_of)
        log(f"  reference amplitude scales fitted (x shipped): {out['scales']}")
    out["cells"] = all_cells(runner, params_of)
    out["score"] = score(out["cells"], paper)
    log(f"  held-out cells within +-25 %: {out['score']['within']}/{out['score']['held_out']}")
    return out


# ------------------------------------------------------------------------------ report
def _fmt_gain(g) -> str:
    return "[" + ", ".join(f"{int(x)}" for x in g) + "]"


def cell_table(sc: dict) -> str:
    lines = ["| table | task | case / K | metric | ours | paper | ours / paper | role |",
             "|---|---|---|---|---|---|---|---|"]
    for r in sc["rows"]:
        where = r["case"] if r["table"] == "II" else _fmt_gain(r["gain"])
        ok = abs(r["ratio"] - 1) <= TOLERANCE
        mark = "" if r["role"] != "held out" else (" ✓" if ok else " ✗")
        fell = f" (fell {r['fell']:.0%})" if r["fell"] > 0 else ""
        lines.append(f"| {r['table']} | {r['task']} | {where} | {r['metric']} | "
                     f"{r['ours']:.3f}{fell} | {r['paper']:.3f} | {r['ratio']:.2f}{mark} | "
                     f"{r['role']} |")
    return "\n".join(lines)


def ordering_text(order: dict) -> str:
    lines = []
    for m, o in order.items():
        lines.append(f"- {m}: ours {' < '.join(map(_fmt_gain, o['ours']))}; paper "
                     f"{' < '.join(map(_fmt_gain, o['paper']))}: "
                     f"{'the same' if o['same'] else 'different'}")
    return "\n".join(lines)


def misses_text(sc: dict) -> str:
    miss = [r for r in sc["rows"] if r["role"] == "held out" and abs(r["ratio"] - 1) > TOLERANCE]
    if not miss:
        return "none"
    return ", ".join(f"{r['task']} {r['case'] if r['table'] == 'II' else _fmt_gain(r['gain'])} "
                     f"{r['metric']} ({r['ratio']:.2f} x)" for r in miss)


def plot(main: dict, path: str) -> None:
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5))
    colors = {"position": "C0", "velocity": "C1", "pitch": "C2"}
    for r in main["score"]["rows"]:
        held = r["role"] == "held out"
        ax.scatter(r["paper"], r["ours"], c=colors[r["metric"]], marker="o" if held else "x",
                   s=28, label=f"{r['metric']} ({'held out' if held else 'fitted'})")
    lo, hi = 0.02, 0.5
    xs = np.geomspace(lo, hi, 10)
    ax.plot(xs, xs, "k-", lw=0.8)
    ax.fill_between(xs, xs * (1 - TOLERANCE), xs * (1 + TOLERANCE), color="0.85", zorder=0,
                    label="±25 %")
    ax.set(xscale="log", yscale="log", xlim=(lo, hi), ylim=(lo, hi),
           xlabel="paper's LQR (RMSE)", ylabel="ours, satyrr plant (RMSE)",
           title="LQR cells of Tables II and IV")
    ticks = [0.02, 0.05, 0.1, 0.2, 0.5]
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(matplotlib.ticker.FixedLocator(ticks))
        axis.set_major_formatter(matplotlib.ticker.FixedFormatter([f"{t:g}" for t in ticks]))
        axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    ax.legend(uniq.values(), uniq.keys(), fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report(main: dict, variants: dict, args, wall: float) -> str:
    sc = main["score"]
    fit = main["fit"]
    shipped = main["shipped_torso_com_x"]
    agree = abs(fit["torso_com_x"] - shipped) <= fit["resolution"] + 1e-9
    sc_fit = main["scales"]
    scales_ok = all(abs(v - 1.0) <= SCALE_FINE_STEP + 1e-9 for v in sc_fit.values())
    from hybrid_lmc_jax.envs.references import Task

    task = Task("velocity")
    lines = [C.header("LQR calibration: the satyrr plant against the paper's LQR column",
                      C.size(False, trials=args.trials), False, wall,
                      mode="identification (LQR only, no training)", trains=False),
             f"- command: `python experiments/lqr_calibration.py --trials {args.trials} "
             f"--seed {args.seed}`" + (" --no-variants" if args.no_variants else ""),
             f"- trials: seed {args.seed}, the same {args.trials} trials (initial lean, "
             "reference draw) in every cell, as `hlmc eval` draws them", "",
             "## What was fitted on what", "",
             f"- **torso_com_x** (the torso CoM's horizontal offset from the axle-hip line, "
             f"torso frame, forward positive) on Table II's Task 1 case 1 only (its position, "
             f"velocity and pitch RMSE): fitted **{fit['torso_com_x']:+.5f} m** (grid "
             f"resolution {fit['resolution']:g} m); shipped "
             f"`PLANT_TORSO_COM_X['satyrr'] = {shipped:+.5f}`: "
             + ("agrees." if agree else "**DIFFERS from the fit: update it.**"),
             f"- **reference amplitudes** on the LQR's velocity cells of Tasks 2 and 3 (3 cases "
             f"each): fitted scales x the shipped ranges: Task 2 {sc_fit['velocity']:.2f}, "
             f"Task 3 {sc_fit['position']:.2f} "
             + ("(the shipped ranges are the fit)." if scales_ok else
                "**(the shipped ranges differ from the fit: update them).**"),
             f"  Shipped: Task 2 peak speed {task.speed} m/s, ramps {task.ramp_time} s, hold "
             f"{task.hold_time} s; Task 3 distance {task.distance} m over {task.move_time} s.",
             "- design choices, not fitted (the variants below show what they do): the legs "
             "are two 0.15 m links with the knee forward; 2.0 kg of the legs' 2.75 kg (the "
             "four hip and knee actuators) sits at the hip. Two were chosen on the held-out "
             f"cells of {', '.join(CHOICE_CASES)} (see the variants): Table II's CoM rises "
             "along the ray from the axle through the torso's CoM (the issue asks the "
             "calibration to decide the CoM's reading), and the leg servos are kp 1,200 / "
             "kv 12 (3 x the stiffness first tried, the same damping).", "",
             "## Held-out result", "",
             f"- **{sc['within']} of {sc['held_out']} held-out cells ({sc['fraction']:.0%}) within "
             f"±25 % of the paper** (goal: >= 80 %): "
             + ("met." if sc["fraction"] >= 0.8 else "**missed**."),
             f"- of them, the {sc['blind_held_out']} cells outside "
             f"{', '.join(CHOICE_CASES)} (which no choice looked at): {sc['blind_within']} "
             f"within ±25 % ({sc['blind_within'] / sc['blind_held_out']:.0%})",
             f"- misses: {misses_text(sc)}",
             "- Table IV's gains ranked (the paper's own gain's row is Table II's Task 2 case 1):",
             ordering_text(sc["ordering"]), "",
             "![ours vs the paper](lqr_calibration.png)", "",
             "## Every cell", "", cell_table(sc), ""]
    if variants:
        lines += ["## Variants (each with its own torso_com_x fitted on Task 1 case 1)", "",
                  "| variant | torso_com_x | T1 case 2 pos / pitch | T1 case 3 pos / pitch | "
                  "held out within ±25 % |", "|---|---|---|---|---|"]
        rows = {"satyrr (shipped)": main, **variants}
        for name, v in rows.items():
            c2, c3 = v["cells"]["table2"][("balance", "case2")], v["cells"]["table2"][("balance", "case3")]
            f2 = f" (fell {c2['fell']:.0%})" if c2["fell"] else ""
            f3 = f" (fell {c3['fell']:.0%})" if c3["fell"] else ""
            lines.append(f"| {name} | {v['used_torso_com_x']:+.4f} | {c2['position']:.3f} / "
                         f"{c2['pitch']:.3f}{f2} | {c3['position']:.3f} / {c3['pitch']:.3f}{f3} | "
                         f"{v['score']['within']}/{v['score']['held_out']} |")
        lines += ["", "Paper: Task 1 case 2 0.116 / 0.038, case 3 0.116 / 0.039.", ""]
    default = ("(written after reading the numbers: see the plant issue's note)\n")
    path = os.path.join(args.out_dir, "lqr_calibration.md")
    lines += ["## Discussion", "", C.keep_section(path, "Discussion", default)]
    return "\n".join(lines)


def _jsonable(d):
    if isinstance(d, dict):
        return {(",".join(map(str, k)) if isinstance(k, tuple) else str(k)): _jsonable(v)
                for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(x) for x in d]
    return d


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=C._positive, default=5, help="trials per cell (5)")
    p.add_argument("--seed", type=int, default=0, help="trial seed (0, as hlmc eval)")
    p.add_argument("--no-variants", action="store_true", help="skip the variant plants")
    p.add_argument("--out-dir", default=os.path.join(C.ROOT, "experiments", "results"))
    args = p.parse_args(argv)
    t0 = time.monotonic()
    paper = paper_cells()
    print("satyrr plant (shipped):")
    main_res = identify(SimOptions(), args.trials, args.seed, paper, scales=True)
    variants = {}
    if not args.no_variants:
        for name, sim in VARIANTS.items():
            print(f"{name}:")
            variants[name] = identify(sim, args.trials, args.seed, paper)
    wall = time.monotonic() - t0
    os.makedirs(args.out_dir, exist_ok=True)
    plot(main_res, os.path.join(args.out_dir, "lqr_calibration.png"))
    C.write(args.out_dir, "lqr_calibration.md", report(main_res, variants, args, wall))
    doc = {"main": main_res, "variants": variants, "trials": args.trials, "seed": args.seed,
           "wall_s": wall, "commit": C.git_commit()}
    C.write(args.out_dir, "lqr_calibration.json", json.dumps(_jsonable(doc), indent=1))
    print(f"wrote {args.out_dir}/lqr_calibration.md ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
