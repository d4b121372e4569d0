"""Figures of the evaluation: tracking against the desired values (like the paper's Fig. 5)
and sweep heatmaps. Matplotlib's object API (no pyplot state); every file is written
atomically (rendered to memory first, then ``atomic_write_bytes``)."""

from __future__ import annotations

import io
import os

import numpy as np

from hybrid_lmc_jax.fileio import atomic_write_bytes


def _figure(rows: int, cols: int, size):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def plot_format(path: str) -> str:
    """The image format of ``path`` from its extension; ValueError if matplotlib can't."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ext = os.path.splitext(os.fspath(path))[1].lower().lstrip(".")
    known = FigureCanvasAgg(Figure()).get_supported_filetypes()
    if ext not in known:
        raise ValueError(f"{path}: unknown image format {ext!r}; use one of "
                         f"{', '.join(sorted(known))}")
    return ext


def figure_bytes(fig, path: str) -> bytes:
    """The figure rendered in the format of ``path``'s extension (nothing written)."""
    buf = io.BytesIO()
    fig.savefig(buf, format=plot_format(path), dpi=120)
    return buf.getvalue()


def save_figure(fig, path: str) -> str:
    return atomic_write_bytes(path, figure_bytes(fig, path))


def plot_tracking(result, path: str, case: int = 0, trial: int = 0, title: str = "") -> str:
    """Position, velocity and pitch (and yaw where the task commands it) of one trial
    against the desired values (dashed), stacked against time; ticks after a fall are not
    drawn. ``result``: an EvalResult with ``traj`` (evaluated with ``record=True``)."""
    return save_figure(tracking_figure(result, case, trial, title), path)


def tracking_figure(result, case: int = 0, trial: int = 0, title: str = ""):
    """The figure of :func:`plot_tracking`."""
    if result.traj is None:
        raise ValueError("the evaluation has no trajectories (record=False)")
    tr = {k: np.array(v[case, trial], np.float64) for k, v in result.traj.items()}
    alive = result.alive_mask()[case, trial]
    for v in tr.values():
        v[~alive] = np.nan
    t = (np.arange(result.episode_steps) + 1) * result.control_dt
    zero = np.zeros_like(t)
    panels = [("position (m)", tr["x"], tr["x_des"]), ("velocity (m/s)", tr["xdot"], tr["xdot_des"]),
              ("pitch (rad)", tr["theta"], np.where(alive, zero, np.nan))]
    if result.commands_yaw:
        panels.append(("yaw (rad)", tr["yaw"], tr["yaw_des"]))
    fig, axes = _figure(len(panels), 1, (7.0, 1.9 * len(panels) + 0.6))
    for ax, (label, actual, desired) in zip(axes[:, 0], panels, strict=True):
        ax.plot(t, actual, color="C0", lw=1.5, label="actual")
        ax.plot(t, desired, color="k", lw=1.2, ls="--", label="desired")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("time (s)")
    fell = bool(result.metrics.fell[case, trial])
    p = result.cases[case]
    head = title or f"{result.task}"
    fig.suptitle(f"{head}: mass {p.mass:g} kg, gear {p.gear:g}, friction {p.friction:g}, "
                 f"CoM {p.com:g} m, trial {trial + 1}" + (" (fell)" if fell else ""),
                 fontsize="medium")
    return fig


def plot_heatmaps(panels: list[tuple[str, np.ndarray, np.ndarray]], xs, ys,
                  xlabel: str, ylabel: str, path: str) -> str:
    """One row per policy: position RMSE and fall fraction over two swept axes.

    panels: (policy label, rmse (len(ys), len(xs)), fell fraction (len(ys), len(xs)))
    already averaged over the other axes.
    """
    return save_figure(heatmap_figure(panels, xs, ys, xlabel, ylabel), path)


def heatmap_figure(panels, xs, ys, xlabel: str, ylabel: str):
    """The figure of :func:`plot_heatmaps`."""
    fig, axes = _figure(len(panels), 2, (9.0, 3.2 * len(panels) + 0.4))
    for row, (label, rmse, fell) in enumerate(panels):
        for col, (data, what, cmap, lim) in enumerate(
                ((rmse, "position RMSE (m)", "viridis", None),
                 (fell, "fraction of trials fallen", "Reds", (0.0, 1.0)))):
            ax = axes[row, col]
            kw = {} if lim is None else {"vmin": lim[0], "vmax": lim[1]}
            im = ax.imshow(data, origin="lower", aspect="auto", cmap=cmap, **kw)
            ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
            ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.set_title(f"{label}: {what}", fontsize="small")
            for (i, j), v in np.ndenumerate(data):
                light = float(im.norm(v)) > 0.6  # viridis is light at the top, Reds dark
                dark_text = light if col == 0 else not light
                ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize="x-small",
                        color="k" if dark_text else "w")
            fig.colorbar(im, ax=ax)
    return fig
