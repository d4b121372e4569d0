"""Plots of a training's ``metrics.jsonl``: the learning curve (return, RMSEs against the
LQR on the same trials) and the learning signals of issue 25 (eq. (3)'s w, var_Pi's two
terms, mu_phi's two parts, alpha, entropy, the executed residual, eq. (6)'s terms).

Host-side, between or after chunks (as :mod:`hybrid_lmc_jax.training.logs`); every PNG is
written atomically.
"""

from __future__ import annotations

import io
import math
import os
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from hybrid_lmc_jax.fileio import atomic_write_bytes
from hybrid_lmc_jax.training.logs import json_record, read_jsonl


def _series(records: Iterable[Mapping], x: str, y: str, group: str | None):
    """{group value: (xs, mean, std)}, pooling `y` over seeds at equal `x`."""
    by_group: dict[Any, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        xv, yv = r.get(x), r.get(y)
        if isinstance(xv, int | float) and isinstance(yv, int | float) and math.isfinite(yv):
            by_group[r.get(group) if group else None][float(xv)].append(float(yv))
    out = {}
    for g, points in by_group.items():
        xs = np.array(sorted(points))
        vals = [np.array(points[v]) for v in xs]
        out[g] = (xs, np.array([v.mean() for v in vals]), np.array([v.std() for v in vals]))
    return out


def _load_records(source) -> list[dict]:
    """Records from a JSON-lines path or an iterable of dicts, converted to plain JSON."""
    if isinstance(source, str | os.PathLike):
        return read_jsonl(source)
    return [json_record(r) for r in source]


def _draw(ax, series, y: str, n_seeds: int) -> dict:
    """Mean line and a +-1 std band per group on one axis; {group: line colour}."""
    if not series:
        ax.text(0.5, 0.5, f"no '{y}' values", ha="center", va="center", transform=ax.transAxes)
    colors = {}
    for g, (xs, mean, std) in series.items():
        label = f"{g}" if g is not None else None
        (line,) = ax.plot(xs, mean, label=label, lw=1.5)
        colors[g] = line.get_color()
        if n_seeds > 1:
            ax.fill_between(xs, mean - std, mean + std, color=line.get_color(), alpha=0.25, lw=0)
    ax.set_ylabel(y)
    ax.grid(True, alpha=0.3)
    return colors


def draw_baseline(ax, baseline: Sequence[Mapping], y: str, group: str | None = None,
                  colors: Mapping | None = None, label: str = "LQR (same trials)") -> None:
    """Each baseline record's value of `y` as a dashed horizontal line, in its group's
    colour (grey without groups), labelled once. The experiments' curves use it too."""
    colors = colors or {}
    for rec in baseline:
        v = rec.get(y)
        if not (isinstance(v, int | float) and math.isfinite(v)):
            continue
        color = colors.get(rec.get(group), "0.3") if group else "0.3"
        ax.axhline(float(v), ls="--", lw=1.2, color=color, label=label)
        label = None


def _baseline_records(baseline) -> list[dict]:
    if baseline is None:
        return []
    return [json_record(r) for r in baseline]


def plot_learning_curve(
    source,
    png_path: str | os.PathLike,
    x: str = "env_steps",
    ys: Sequence[str] = ("eval_return",),
    group: str | None = None,
    title: str | None = None,
    baseline: Iterable[Mapping] | None = None,
    baseline_label: str = "LQR",
    signals: bool = True,
) -> str:
    """Plot `ys` against `x` from a JSON-lines file or records, one panel per y; atomic PNG.

    Records carrying a ``seed`` key are averaged across seeds at equal `x`: the line is the
    mean and the band +-1 standard deviation over seeds. `group` (e.g. ``"method"``) draws
    one line per value of that key. Non-finite and missing values are skipped. `baseline`:
    records (e.g. the LQR's evaluation on the same trials, :func:`lqr_baseline`) whose
    values of `ys` are drawn as dashed lines, one per record, in the colour of the group
    the record names. Returns the path. Uses matplotlib's Agg canvas directly (no pyplot,
    no global backend change). ``signals``: when the records carry learning signals
    (:data:`SIGNAL_PANELS`), also write :func:`plot_learning_signals`' figure beside
    `png_path`, as ``learning_signals.png``.
    """
    records = _load_records(source)
    fig = learning_curve_figure(records, x, ys, group, title, baseline, baseline_label)
    path = _write_png(fig, png_path)
    if signals and _has_signals(records):
        plot_learning_signals(records, os.path.join(os.path.dirname(os.path.abspath(path)),
                                                    "learning_signals.png"),
                              x, group, title, baseline, baseline_label)
    return path


def _write_png(fig, png_path) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    return atomic_write_bytes(png_path, buf.getvalue())


def learning_curve_figure(source, x: str = "env_steps", ys: Sequence[str] = ("eval_return",),
                          group: str | None = None, title: str | None = None,
                          baseline: Iterable[Mapping] | None = None,
                          baseline_label: str = "LQR"):
    """The matplotlib Figure of :func:`plot_learning_curve` (same arguments, no file)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ys = (ys,) if isinstance(ys, str) else tuple(ys)
    records = _load_records(source)
    if not any(y in r for r in records for y in ys):
        raise ValueError(f"no record has any of {list(ys)} (of {len(records)} records)")
    base = _baseline_records(baseline)
    n_seeds = len({r.get("seed") for r in records if "seed" in r})
    fig = Figure(figsize=(6.4, 2.6 * len(ys) + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(ys), 1, sharex=True, squeeze=False)[:, 0]
    for ax, y in zip(axes, ys, strict=True):
        colors = _draw(ax, _series(records, x, y, group), y, n_seeds)
        draw_baseline(ax, base, y, group, colors, f"{baseline_label} (same trials)")
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize="small")
    axes[-1].set_xlabel(x)
    suffix = f" (mean \u00b1 std over {n_seeds} seeds)" if n_seeds > 1 else ""
    fig.suptitle((title or "learning curve") + suffix, fontsize="medium")
    return fig


# (title, ((record key, line style, legend label), ...), what the panel shows): the
# learning signals of a training (issue 25), one panel each, skipped without values.
# "eval": an evaluation's (selection.eval_summary); "update": a chunk's update metrics,
# drawn from the chunks that updated only (the others hold zeros); "baseline": the
# baseline's values are drawn dashed (the LQR's eq. (6) terms on the same trials).
SIGNAL_PANELS = (
    ("eq. (3): w = \u03c3_H\u00b2 / (\u03c3_H\u00b2 + var_\u03a0)",
     (("eval_w", "-", None),), "eval"),
    ("eq. (5): var_\u03a0 = members' variance + disagreement",
     (("eval_var_members", "-", "mean_m \u03c3_m\u00b2"),
      ("eval_var_disagreement", "--", "mean_m \u03bc_m\u00b2 - \u03bc_\u03a0\u00b2")), "eval"),
    ("eq. (3): \u03bc_\u03c6 = w \u03bc_\u03a0 + (1 - w) \u03bc_H (pre-tanh)",
     (("eval_mu_pi_share", "-", "w \u03bc_\u03a0 (ensemble)"),
      ("eval_mu_h_share", "--", "(1 - w) \u03bc_H (LQR prior)")), "eval"),
    ("temperature \u03b1", (("alpha", "-", "mean"), ("alpha_max", ":", "hottest member")),
     "update"),
    ("members' entropy", (("entropy", "-", None),), "update"),
    ("executed residual \u03c4_\u03c6 (N m)",
     (("eval_tau_phi_mean", "-", "mean"), ("eval_tau_phi_std", ":", "spread (std)")), "eval"),
    ("eq. (6) tracking term / episode", (("eval_reward_tracking", "-", None),), "baseline"),
    ("eq. (6) in-band indicator / episode", (("eval_reward_in_band", "-", None),), "baseline"),
    ("eq. (6) improving indicator / episode", (("eval_reward_improving", "-", None),),
     "baseline"),
)


def _has_value(records: Sequence[Mapping], key: str) -> bool:
    return any(isinstance(v := r.get(key), int | float) and math.isfinite(v) for r in records)


def _has_signals(records: Sequence[Mapping]) -> bool:
    """Whether any record carries an evaluation's learning signal."""
    return any(_has_value(records, k) for _, keys, kind in SIGNAL_PANELS if kind != "update"
               for k, *_ in keys)


def plot_learning_signals(source, png_path: str | os.PathLike, x: str = "env_steps",
                          group: str | None = None, title: str | None = None,
                          baseline: Iterable[Mapping] | None = None,
                          baseline_label: str = "LQR") -> str:
    """The learning signals (:data:`SIGNAL_PANELS`) against `x`, one panel each, as
    :func:`plot_learning_curve` draws its curves (seeds pooled, `group`, `baseline`);
    panels without values (w and var_Pi of a method without fusion, alpha of DDPG) are
    left out. Atomic PNG; returns the path."""
    return _write_png(learning_signals_figure(source, x, group, title, baseline,
                                              baseline_label), png_path)


def learning_signals_figure(source, x: str = "env_steps", group: str | None = None,
                            title: str | None = None, baseline: Iterable[Mapping] | None = None,
                            baseline_label: str = "LQR"):
    """The matplotlib Figure of :func:`plot_learning_signals` (same arguments, no file)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    records = _load_records(source)
    updated = [r for r in records if r.get("learning", 1.0) != 0]
    panels = [(t, keys, kind) for t, keys, kind in SIGNAL_PANELS
              if any(_has_value(updated if kind == "update" else records, k) for k, *_ in keys)]
    if not panels:
        raise ValueError(f"no record has a learning signal (of {len(records)} records)")
    groups = sorted({r.get(group) for r in records} if group else {None}, key=str)
    palette = {g: f"C{i % 10}" for i, g in enumerate(groups)}
    n_seeds = len({r.get("seed") for r in records if "seed" in r})
    rows = -(-len(panels) // 2)
    fig = Figure(figsize=(11.0, 2.4 * rows + 0.7), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 2, sharex=True, squeeze=False).ravel()
    for ax, (name, keys, kind) in zip(axes, panels, strict=False):
        _draw_panel(ax, updated if kind == "update" else records, x, keys, group, palette,
                    n_seeds)
        if kind == "baseline":
            draw_baseline(ax, _baseline_records(baseline), keys[0][0], group, palette,
                           f"{baseline_label} (same trials)")
        ax.set_title(name, fontsize="medium")
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize="small")
    for ax in axes[len(panels):]:
        ax.set_axis_off()
    for ax in axes[max(len(panels) - 2, 0):len(panels)]:
        ax.set_xlabel(x)
        ax.xaxis.set_tick_params(labelbottom=True)
    suffix = f" (mean \u00b1 std over {n_seeds} seeds)" if n_seeds > 1 else ""
    fig.suptitle(f"learning signals: {title or 'training'}{suffix}", fontsize="medium")
    return fig


def _draw_panel(ax, records, x: str, keys, group: str | None, palette: dict,
                n_seeds: int) -> None:
    """One line per (group, key): the group's colour, the key's style; a +-1 std band
    over seeds; a label per key (the group named too when there are several)."""
    for key, style, label in keys:
        for g, (xs, mean, std) in _series(records, x, key, group).items():
            name = ", ".join(str(p) for p in (g if len(palette) > 1 else None, label)
                             if p is not None) or None
            ax.plot(xs, mean, ls=style, lw=1.5, color=palette.get(g, "C0"), label=name)
            if n_seeds > 1:
                ax.fill_between(xs, mean - std, mean + std, color=palette.get(g, "C0"),
                                alpha=0.2, lw=0)
    ys = np.concatenate([ln.get_ydata() for ln in ax.get_lines()] or [np.ones(1)])
    if keys[0][0] == "alpha" and ys.min() > 0 and ys.max() > 10 * ys.min():
        ax.set_yscale("log")  # a temperature running away (BCF's reached 3,700)
    if keys[0][0] == "eval_w":
        ax.set_ylim(0.0, 1.0)  # w's range: the LQR's mean alone at 0, the ensemble's at 1
    ax.grid(True, alpha=0.3)
