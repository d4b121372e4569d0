"""What eq. (3)'s LQR prior adds on top of the LQR by itself: Hybrid LMC with mu_Pi = 0.

Hybrid LMC executes tau_c = tau_LQR + action_scale * tanh(mu_phi) (eq. (2), Algorithm 1
line 8, deterministic at evaluation), with mu_phi = w mu_Pi + (1 - w) mu_H (eq. (3)),
w = sigma_H^2 / (sigma_H^2 + var_Pi) and mu_H the LQR's own action ("the same with an
original action from LQR"). So the LQR torque enters twice: once added, once through
the prior's mean inside the residual's tanh, with weight 1 - w. This script evaluates
that second path alone, no network and no training: the residual
tau_phi = action_scale * tanh((1 - w) tau_LQR / u), for w on a grid (w = 1: the LQR
alone; the Table II trainings ended at w = 0.42-0.60) and two units u of mu_H:

- ``action``: u = action_scale (1 N m), this package's reading: mu_H = tau_LQR /
  action_scale, the LQR's torque in the residual's own action units;
- ``torque_limit``: u = the wheel torque limit (8 N m): the LQR's torque in the
  actuator's normalized units (the paper gives neither the residual's bound nor these
  units).

On Task 2 (velocity), cases 1-3, the tables' trials (``common.evaluate_grid``), with the
paper's gain and with Table IV's three gains at a few w.

    python experiments/prior_mean.py [--quick] [--trials T] [--out-dir DIR]
"""

from __future__ import annotations

import json
import os
import sys
import time

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402
from paper_values import TABLE4  # noqa: E402

W_GRID = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 1 / 3, 0.25)
QUICK_W = (1.0, 0.5)
GAIN_W = (1.0, 0.5)  # the w at which Table IV's gains are tested
TASK = "velocity"


def prior_only_policy(p, obs, tau_lqr, key):
    """p = (w, u): the residual tanh((1 - w) mu_H) in action units, mu_H = tau_LQR / u
    (eq. (3)'s mean with mu_Pi = 0)."""
    del obs, key
    w, u = p[0], p[1]
    return jnp.reshape(jnp.tanh((1.0 - w) * tau_lqr / u), (1,)).astype(jnp.float32)


def rows_of(ws, units: dict, gains: list) -> list[dict]:
    """The evaluated policies: every w x unit at the paper's gain (gains[0]), then every
    other gain at GAIN_W with the package's units."""
    rows = [dict(w=float(w), units=name, u=float(u), gain=list(gains[0]))
            for name, u in units.items() for w in ws]
    rows += [dict(w=float(w), units="action", u=float(units["action"]), gain=list(g))
             for g in gains[1:] for w in GAIN_W]
    return rows


def evaluate(env_cfg, rows: list[dict], trials: int) -> list[dict]:
    params = np.asarray([[r["w"], r["u"]] for r in rows], np.float32)
    gains = np.asarray([r["gain"] for r in rows], np.float32)
    cells = C.evaluate_grid(env_cfg, None, params, [1.0] * len(rows), (TASK,), trials=trials,
                            gains=gains, policy=prior_only_policy)
    for i, r in enumerate(rows):
        r["cells"] = {c: dict(position=float(cells.rmse[i, 0, k, :, 0].mean()),
                              velocity=float(cells.rmse[i, 0, k, :, 1].mean()),
                              pitch=float(cells.rmse[i, 0, k, :, 2].mean()),
                              ret=float(cells.ret[i, 0, k].mean()),
                              lasted=float(cells.lasted[i, 0, k].mean()))
                      for k, c in enumerate(C.CASE_NAMES)}
    return rows


def _cell(v: dict, base: dict) -> str:
    fell = "" if v["lasted"] > 0.999 else f", lasted {v['lasted']:.2f}"
    return (f"{v['position']:.3f} / {v['velocity']:.3f} / {v['pitch']:.3f} "
            f"({v['velocity'] / base['velocity']:.1f} x{fell})")


def table(rows: list[dict], base_of) -> str:
    """One line a row: w, units, gain, then each case's position / velocity / pitch RMSE
    and the velocity RMSE over the LQR's with the same gain."""
    lines = ["| w | mu_H units | K | " + " | ".join(
        f"{c}: position / velocity / pitch (velocity x LQR)" for c in C.CASE_NAMES) + " |",
             "|---|---|---|" + "---|" * len(C.CASE_NAMES)]
    for r in rows:
        base = base_of(r)
        lines.append(f"| {r['w']:.2f} | {r['units']} (u = {r['u']:g} N m) | "
                     f"{[int(g) for g in r['gain']]} | "
                     + " | ".join(_cell(r["cells"][c], base["cells"][c])
                                  for c in C.CASE_NAMES) + " |")
    return "\n".join(lines)


def plot(rows: list[dict], gain0: list, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for name in dict.fromkeys(r["units"] for r in rows):
        sel = [r for r in rows if r["units"] == name and r["gain"] == gain0]
        w = [r["w"] for r in sel]
        for ax, key in zip(axes, ("velocity", "position"), strict=True):
            y = [r["cells"]["case1"][key] for r in sel]
            fell = [r["cells"]["case1"]["lasted"] < 0.999 for r in sel]
            ax.plot(w, y, marker="o", label=f"mu_H units: {name} (u = {sel[0]['u']:g} N m)")
            ax.scatter([a for a, f in zip(w, fell, strict=True) if f],
                       [b for b, f in zip(y, fell, strict=True) if f], marker="x", c="k", s=50,
                       zorder=3)
    for ax, key, unit in zip(axes, ("velocity", "position"), ("m/s", "m"), strict=True):
        ax.set_xlabel("eq. (3)'s w (1 = the LQR alone)")
        ax.set_ylabel(f"{key} RMSE ({unit}), Task 2 case 1")
        ax.invert_xaxis()
        ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    axes[1].set_title("x: a trial fell", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    a = C.parse_args(__doc__.splitlines()[0], argv)
    sz = C.size(a.quick, trials=a.trials)
    env_cfg = C.train_config("hybrid_lmc", (TASK,), sz).env
    units = {"action": env_cfg.action_scale, "torque_limit": env_cfg.sim.wheel_torque_limit}
    gains = [list(env_cfg.lqr_gains)] + [list(g) for g in TABLE4]
    t0 = time.monotonic()
    rows = evaluate(env_cfg, rows_of(QUICK_W if a.quick else W_GRID, units, gains), sz.trials)
    wall = time.monotonic() - t0

    def base_of(r):  # the LQR alone (w = 1) with the row's gain
        return next(b for b in rows if b["w"] == 1.0 and b["gain"] == r["gain"])

    doc = dict(rows=rows, units=units, task=TASK, trials=sz.trials, plant=env_cfg.plant,
               action_scale=env_cfg.action_scale, sigma_h2=0.4, wall_s=wall, quick=a.quick,
               measured=C.provenance())
    C.write(a.out_dir, "prior_mean.json", json.dumps(doc, indent=1) + "\n")
    plot(rows, gains[0], os.path.join(a.out_dir, "prior_mean.png"))
    md = os.path.join(a.out_dir, "prior_mean.md")
    discussion = C.keep_section(md, "Discussion", "(to be written after reading the "
                                "numbers)\n")
    first = [r for r in rows if r["gain"] == gains[0]]
    text = (C.header("Eq. (3)'s LQR prior alone on top of the LQR (mu_Pi = 0)", sz, a.quick,
                     wall, mode=("QUICK (CPU smoke run, not a result)" if a.quick
                                 else "full-size evaluation, no training"),
                     trains=False, plant=env_cfg.plant)
            + f"\nResidual tau_phi = {env_cfg.action_scale:g} N m x tanh((1 - w) tau_LQR / u) "
              f"on top of tau_LQR, Task 2 (velocity), {sz.trials} trials a cell (the "
              "tables' keys). Cells: position (m) / velocity (m/s) / pitch (rad) RMSE, and "
              "the velocity RMSE over the LQR's with the same gain.\n\n"
            + "## 1. The paper's gain, w and the units of mu_H\n\n" + table(first, base_of)
            + "\n\n## 2. Table IV's gains (mu_H in action units)\n\n"
            + table([r for r in rows if r["gain"] != gains[0]], base_of)
            + "\n\nFigure: prior_mean.png (Task 2 case 1).\n\n## Discussion\n\n" + discussion)
    C.write(a.out_dir, "prior_mean.md", text)
    print(f"wrote {md} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
