"""Host-side logging between jitted chunks: JSON lines, TensorBoard, progress, and the
LQR baseline of the plots (the plots themselves: :mod:`hybrid_lmc_jax.training.curves`).

None of this runs under jit: the trainer returns reduced metrics from each jitted chunk
and calls these between chunks (brax's ``progress_fn`` pattern).

JSON lines are strict JSON: NaN and +-inf are written as ``null`` (so every line parses
with any JSON reader); :func:`read_jsonl` reads them back as None.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from collections.abc import Mapping
from typing import Any

from hybrid_lmc_jax.fileio import to_jsonable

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
    on the first update, at most every `interval` seconds after, and on :meth:`close`
    (unless nothing was done: a resumed run that had finished prints no line).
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
        elif self.steps > self.initial:  # a resumed, finished run did nothing to report
            self._print(time.monotonic())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def lqr_baseline(cfg, runs) -> list[dict]:
    """The LQR on the evaluation trials of each of ``runs`` (trained with TrainConfig
    ``cfg``), one record per run: ``{"run",
    "eval_return", "eval_rmse_position", ...}``. The trials are the training's: the eval
    keys ``PRNGKey(10_000 + seed)`` of ``program._build_program``, the run's case range,
    task and mask, through the trainer's own ``evaluate`` of an ``lqr`` config (the
    numbers of ``bench.lqr_evaluations``, without building and initializing a whole
    program: one compiled rollout of ``eval_trials`` robots per run)."""
    import jax
    import jax.numpy as jnp

    from hybrid_lmc_jax.training.runs import run_arrays
    from hybrid_lmc_jax.training.selection import eval_summary, make_evaluate
    from hybrid_lmc_jax.training.train_config import for_method
    from hybrid_lmc_jax.training.trainer import make_train

    lcfg = for_method(cfg, "lqr")
    runs = [r._replace(method="lqr") for r in runs]
    tr = make_train(lcfg)
    keys = jnp.stack([jax.random.PRNGKey(10_000 + r.seed) for r in runs])
    lo, hi = (jnp.asarray([getattr(r, k) for r in runs], jnp.float32)
              for k in ("phys_lo", "phys_hi"))
    ev = jax.jit(make_evaluate(lcfg, tr.env, tr.spec, actor_axis=None))
    acc = jax.device_get(ev(None, lo, hi, *run_arrays(lcfg, runs), keys))
    return [{"run": run.name, **eval_summary(jax.tree_util.tree_map(lambda x, i=i: x[i], acc),
                                             tr.env)} for i, run in enumerate(runs)]
