"""Physical-parameter sweeps: every point of a grid (the product of the mass, gear,
friction, CoM and torso-CoM-offset lists) x trials in ONE batched evaluation (one compilation per policy
spec and grid size, whatever the grid's values), one CSV row per point and policy, and
heatmaps of position RMSE and falls over two chosen axes (means over the other axes)."""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Sequence

import numpy as np

from hybrid_lmc_jax.evaluation.evaluate import EvalResult, evaluate_policy
from hybrid_lmc_jax.fileio import atomic_write_text
from hybrid_lmc_jax.robot import AXES, PhysicalParams


def grid(mass: Sequence[float], gear: Sequence[float], friction: Sequence[float],
         com: Sequence[float], torso_com_x: Sequence[float]) -> list[PhysicalParams]:
    """The product of the lists (in :data:`~hybrid_lmc_jax.robot.AXES` order, mass
    slowest); ValueError if a value is out of range or a list is empty."""
    lists = (mass, gear, friction, com, torso_com_x)
    for name, values in zip(AXES, lists, strict=True):
        if len(values) == 0:
            raise ValueError(f"--{name.replace('_', '-')} needs at least one value")
    return [PhysicalParams(*p) for p in itertools.product(*lists)]


def run_sweep(env_config, policy_apply, params, points: Sequence[PhysicalParams],
              trials: int = 5, seed: int = 0, gains=None, n_steps=None,
              devices: int | None = None) -> EvalResult:
    """All points x trials in one batched call (:func:`evaluate_policy`), split across
    ``devices`` devices (default: all); the trials are the same at every point (same
    keys), so points differ only in their physics."""
    return evaluate_policy(env_config, policy_apply, params, points, trials, seed, gains,
                           record=False, n_steps=n_steps, devices=devices)


def columns(commands_yaw: bool) -> list[str]:
    rmse = ["rmse_position", "rmse_velocity", "rmse_pitch"] + (["rmse_yaw"] if commands_yaw else [])
    return ["policy", "method", *AXES, "trials", *rmse, "fell", "lasted"]


def rows(policy: str, method: str, result: EvalResult) -> list[dict]:
    """One dict per grid point, keyed by :func:`columns`."""
    out = []
    for c, p in enumerate(result.cases):
        s = result.summary(c)
        row = {"policy": policy, "method": method, **p.as_dict(), "trials": result.trials}
        row.update({f"rmse_{k}": v for k, v in s["rmse"].items()})
        row.update(fell=s["fell"], lasted=s["lasted"])
        out.append(row)
    return out


def csv_text(all_rows: list[dict], commands_yaw: bool) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns(commands_yaw), lineterminator="\n")
    w.writeheader()
    for r in all_rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def write_csv(path: str, all_rows: list[dict], commands_yaw: bool) -> str:
    return atomic_write_text(path, csv_text(all_rows, commands_yaw))


def choose_axes(values: dict[str, Sequence[float]], requested: Sequence[str] | None = None
                ) -> tuple[str, str]:
    """(x axis, y axis): ``requested`` (two distinct names of :data:`AXES`), else the first
    two axes with more than one value, completed in the order of :data:`AXES`."""
    if requested:
        req = tuple(requested)
        if len(req) != 2 or len(set(req)) != 2 or any(a not in AXES for a in req):
            raise ValueError(f"--axes needs two different names of {', '.join(AXES)}, got "
                             f"{','.join(req)}")
        return req[0], req[1]
    varying = [a for a in AXES if len(set(values[a])) > 1]
    rest = [a for a in AXES if a not in varying]
    chosen = (varying + rest)[:2]
    return chosen[0], chosen[1]


def heatmap(policy_rows: list[dict], x: str, y: str, key: str) -> tuple[list, list, np.ndarray]:
    """(x values, y values, mean of ``key`` over the other axes (len(ys), len(xs)))."""
    xs = sorted({r[x] for r in policy_rows})
    ys = sorted({r[y] for r in policy_rows})
    total = np.zeros((len(ys), len(xs)))
    count = np.zeros((len(ys), len(xs)))
    for r in policy_rows:
        i, j = ys.index(r[y]), xs.index(r[x])
        total[i, j] += float(r[key])
        count[i, j] += 1
    return xs, ys, total / np.maximum(count, 1)


def sweep_figure(all_rows: list[dict], axes: tuple[str, str]):
    """Heatmaps of position RMSE and of the fraction of fallen trials, one row per policy
    (means over the axes not shown)."""
    from hybrid_lmc_jax.evaluation.plots import heatmap_figure

    x, y = axes
    panels, xs, ys = [], [], []
    for label in dict.fromkeys(r["policy"] for r in all_rows):
        pr = [{**r, "fell_fraction": r["fell"] / r["trials"]} for r in all_rows
              if r["policy"] == label]
        xs, ys, rmse = heatmap(pr, x, y, "rmse_position")
        _, _, fell = heatmap(pr, x, y, "fell_fraction")
        panels.append((label, rmse, fell))
    units = {"mass": "torso mass (kg)", "gear": "gear scale", "friction": "friction scale",
             "com": "CoM shift (m)", "torso_com_x": "torso CoM offset (m)"}
    return heatmap_figure(panels, xs, ys, units[x], units[y])


def plot_sweep(all_rows: list[dict], axes: tuple[str, str], path: str) -> str:
    """Write :func:`sweep_figure` to ``path`` (atomically)."""
    from hybrid_lmc_jax.evaluation.plots import save_figure

    return save_figure(sweep_figure(all_rows, axes), path)
