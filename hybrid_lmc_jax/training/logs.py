"""Host-side logging between jitted chunks: JSON lines, TensorBoard, progress, plots.

None of this runs under jit: the trainer returns reduced metrics from each jitted chunk
and calls these between chunks (brax's ``progress_fn`` pattern).

JSON lines are strict JSON: NaN and +-inf are written as ``null`` (so every line parses
with any JSON reader); :func:`read_jsonl` reads them back as None.
"""

from __future__ import annotations

import io
import json
import math
import os
import sys
import time
import warnings
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from hybrid_lmc_jax.fileio import atomic_write_bytes, to_jsonable

# --------------------------------------------------------------------------------- JSON lines


def _finite_or_none(x: Any) -> Any:
    """Replace non-finite floats by None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite_or_none(v) for v in x]
    return x


def json_record(record: Mapping[str, Any]) -> dict:
    """`record` with numpy/jax scalars as Python ints/floats and NaN/inf as None."""
    return _finite_or_none(to_jsonable(dict(record)))


class JsonlLogger:
    """Append one JSON object per :meth:`log` call to `path`, flushed line by line.

    Re-opening an existing file appends (resumable runs); if the previous run died in the
    middle of a line, a newline is added first so the next record parses.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        self._file = open(self.path, "a+b")  # noqa: SIM115 (closed in close())
        self._file.seek(0, os.SEEK_END)
        if self._file.tell() > 0:
            self._file.seek(-1, os.SEEK_END)
            if self._file.read(1) != b"\n":
                self._file.write(b"\n")

    def log(self, record: Mapping[str, Any]) -> dict:
        """Write `record` as one line; returns the converted dict."""
        rec = json_record(record)
        line = json.dumps(rec, allow_nan=False, separators=(",", ":")) + "\n"
        self._file.write(line.encode())
        self._file.flush()
        return rec

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> JsonlLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """Records of a JSON-lines file, skipping blank and malformed (partial) lines."""
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict):
                out.append(rec)
    return out


# -------------------------------------------------------------------------------- TensorBoard

_TB_WARNED = False


def _warn_no_tensorboard(err: Exception) -> None:
    """Warn once per process that TensorBoard logging is off."""
    global _TB_WARNED
    if not _TB_WARNED:
        _TB_WARNED = True
        warnings.warn(f"tensorboardX unavailable ({err}); TensorBoard logging is off", stacklevel=3)


class TensorBoardLogger:
    """Scalars to TensorBoard through tensorboardX; a no-op (one warning) if it is missing."""

    def __init__(self, logdir: str | os.PathLike):
        self.logdir = os.fspath(logdir)
        try:
            from tensorboardX import SummaryWriter
        except ImportError as e:
            _warn_no_tensorboard(e)
            self._writer = None
        else:
            self._writer = SummaryWriter(self.logdir)

    @property
    def enabled(self) -> bool:
        """Whether events are being written."""
        return self._writer is not None

    def log(self, step: int, record: Mapping[str, Any]) -> None:
        """add_scalar for each numeric value of `record` (others are skipped)."""
        if self._writer is None:
            return
        for key, value in to_jsonable(dict(record)).items():
            if isinstance(value, int | float) and not isinstance(value, bool):
                self._writer.add_scalar(key, value, int(step))
        self._writer.flush()

    def close(self) -> None:
        """Flush and close the writer."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> TensorBoardLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------------- progress


def _short(v: Any) -> str:
    """Compact value: 4 significant digits for floats, SI suffix for large counts."""
    v = to_jsonable(v)
    if isinstance(v, bool) or not isinstance(v, int | float):
        return str(v)
    if isinstance(v, int):
        return _si(v)
    return f"{v:.4g}"


def _si(n: float) -> str:
    """1234567 -> '1.23M'."""
    for div, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(n) >= div:
            return f"{n / div:.3g}{suffix}"
    return f"{n:.3g}" if isinstance(n, float) else str(n)


def _default_disable(file) -> bool:
    """Bars only on an interactive terminal and never on CI."""
    if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
        return True
    isatty = getattr(file, "isatty", None)
    return not (isatty and isatty())


class Progress:
    """Progress over env steps: a tqdm bar on a TTY, else one summary line every `interval` s.

    ``update(n, **fields)`` advances by n env steps and sets the shown fields (e.g.
    ``ret=..., rmse=..., alpha=..., var_pi=..., var_h=..., devices="1xH100"``); steps/s
    and the ETA are computed here, from the first update on once there is a second (the
    first update comes after the first chunk, which carries the compilation: counting it
    would put the ETA of a CPU run far too high for most of the run; until the second,
    the line says ``eta ?``). `disable=None` turns the bar off when `file` (default
    stdout) is not a TTY or ``CI`` is true; then a line like
    ``train: 1.02M/5M steps (20%) 512k steps/s eta 7.8s | ret=12.3 rmse=0.041`` is printed
    on the first update, at most every `interval` seconds after, and on :meth:`close`.
    """

    def __init__(
        self,
        total_steps: int,
        desc: str = "train",
        disable: bool | None = None,
        interval: float = 30.0,
        file=None,
        initial: int = 0,
    ):
        self.total = int(total_steps)
        self.desc = desc
        self.interval = float(interval)
        self.file = sys.stdout if file is None else file
        self.disable = _default_disable(self.file) if disable is None else bool(disable)
        self.steps = self.initial = int(initial)  # a resumed run starts at ``initial``
        self.fields: dict[str, Any] = {}
        self._t0 = time.monotonic()
        self._last_print: float | None = None
        self._first: tuple[float, int] | None = None  # (time, steps) at the first update
        self._closed = False
        self._bar = None
        if not self.disable:
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=self.total,
                initial=self.initial,
                desc=desc,
                unit="step",
                unit_scale=True,
                file=self.file,
                dynamic_ncols=True,
            )

    def update(self, n: int, **fields: Any) -> None:
        """Advance by `n` env steps and set postfix fields."""
        self.steps += int(n)
        self.fields.update(fields)
        now = time.monotonic()
        if self._first is None:
            self._first = (now, self.steps)
        if self._bar is not None:
            self._bar.set_postfix({k: _short(v) for k, v in self.fields.items()}, refresh=False)
            self._bar.update(int(n))
            return
        if self._last_print is None or now - self._last_print >= self.interval:
            self._print(now)

    def summary(self, now: float | None = None) -> str:
        """The one-line summary used in non-TTY mode."""
        now = time.monotonic() if now is None else now
        elapsed = max(now - self._t0, 1e-9)
        rate = (self.steps - self.initial) / elapsed  # steps of this process, not resumed ones
        settled = (self._first is not None and self.steps > self._first[1]
                   and now > self._first[0])
        if settled:
            rate = (self.steps - self._first[1]) / (now - self._first[0])  # compile left out
        pct = 100.0 * self.steps / self.total if self.total else 100.0
        left = max(self.total - self.steps, 0)
        if not left or rate <= 0:
            eta = f"took {elapsed:.1f}s"
        else:  # before a second update the rate holds the compilation: no ETA from it
            eta = f"eta {left / rate:.1f}s" if settled else "eta ?"
        head = (
            f"{self.desc}: {_si(self.steps)}/{_si(self.total)} steps ({pct:.0f}%) "
            f"{_si(rate)} steps/s {eta}"
        )
        tail = " ".join(f"{k}={_short(v)}" for k, v in self.fields.items())
        return f"{head} | {tail}" if tail else head

    def write(self, text: str) -> None:
        """Print a message without breaking the bar (tqdm.write on a TTY)."""
        if self._bar is not None:
            self._bar.write(text, file=self.file)
        else:
            print(text, file=self.file, flush=True)

    def _print(self, now: float) -> None:
        self._last_print = now
        print(self.summary(now), file=self.file, flush=True)

    def close(self) -> None:
        """Close the bar, or print the final summary line (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        else:
            self._print(time.monotonic())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -------------------------------------------------------------------------------------- plots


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


def lqr_baseline(program) -> list[dict]:
    """The LQR on each run's own evaluation trials, one record per run: ``{"run",
    "eval_return", "eval_rmse_position", ...}``. The trials are the training's: the eval
    keys ``PRNGKey(10_000 + seed)`` of ``program._build_program``, the run's case range,
    task and mask, through the trainer's own ``evaluate`` of an ``lqr`` config (the
    numbers of ``bench.lqr_evaluations``, without building and initializing a whole
    program: one compiled rollout of ``eval_trials`` robots per run)."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from hybrid_lmc_jax.training.runs import run_arrays
    from hybrid_lmc_jax.training.selection import eval_summary
    from hybrid_lmc_jax.training.trainer import make_train

    cfg = program.trainer.config
    lcfg = dataclasses.replace(cfg, method="lqr", members=None)
    runs = [r._replace(method="lqr") for r in program.runs]
    tr = make_train(lcfg)
    keys = jnp.stack([jax.random.PRNGKey(10_000 + r.seed) for r in runs])
    lo, hi = (jnp.asarray([getattr(r, k) for r in runs], jnp.float32)
              for k in ("phys_lo", "phys_hi"))
    ev = jax.jit(jax.vmap(tr.evaluate, in_axes=(None, 0, 0, 0, 0, 0, 0)))
    acc = jax.device_get(ev(None, lo, hi, *run_arrays(lcfg, runs), keys))
    return [{"run": run.name, **eval_summary(jax.tree_util.tree_map(lambda x, i=i: x[i], acc),
                                             tr.env)} for i, run in enumerate(runs)]
