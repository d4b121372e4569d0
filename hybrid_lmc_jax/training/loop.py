"""The host side of training: runs (seeds x cases) as one vmapped program, chunk by chunk.

Between jitted chunks the host shows progress (env steps, env steps/s, return, tracking
RMSE, temperature, sigma_Pi^2 against sigma_H^2), appends to ``metrics.jsonl`` and the
TensorBoard log, runs the deterministic evaluation and writes checkpoints. Files of a run
directory ``DIR``:

    DIR/config.json         the TrainConfig and the runs
    DIR/metrics.jsonl       one line per chunk and run
    DIR/tb/                 TensorBoard events
    DIR/checkpoints/        ckpt_{iteration}.npz (atomic; the last 3 are kept)
    DIR/policy.npz          the exported policy (one run) or DIR/<run>/policy.npz (several)
    DIR/learning_curve.png  evaluation return and position RMSE against env steps

Ctrl-C writes a checkpoint of the last completed chunk, then exits. A non-finite loss or
parameter stops training with a message naming the iteration and the quantity; the last
good checkpoint stays as it was.

The host loop's parts, one module each: the runs (:mod:`.runs`), the device layout
(:mod:`.sharding`), the jitted programs (:mod:`.program`), the background compiles
(:mod:`.compile_ahead`), the batched evaluations (:mod:`.pending_evals`) and config.json
(:mod:`.configio`). Their public names are importable from here too.
"""

from __future__ import annotations

import math
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax import xla_options
from hybrid_lmc_jax.distributed import host_value, is_primary
from hybrid_lmc_jax.training.checkpoint import CheckpointManager
from hybrid_lmc_jax.training.compile_ahead import (
    Ahead,
    compile_programs,
    prefetch,
    program_args,
    take,
)
from hybrid_lmc_jax.training.configio import (
    config_doc,
    has_training,
    load_config,
    same_config,
    save_config,
)
from hybrid_lmc_jax.training.logs import JsonlLogger, Progress, TensorBoardLogger
from hybrid_lmc_jax.training.pending_evals import (
    LaneEvals,
    PendingEvals,
    eval_records,
    selection_scores,
)
from hybrid_lmc_jax.training.program import Program, build_program, memory_plan, state_spec
from hybrid_lmc_jax.training.runs import Run, check_runs, make_runs, run_arrays
from hybrid_lmc_jax.training.selection import raw_actor
from hybrid_lmc_jax.training.sharding import (
    LAYOUTS,
    layout_of,
    resolve_devices,
    state_sharding,
)
from hybrid_lmc_jax.training.trainer import TrainConfig, TrainState

__all__ = [
    "LAYOUTS", "Ahead", "PendingEvals", "Program", "Progress", "Run", "TensorBoardLogger",
    "TrainResult", "TrainingStopped", "build_program", "check_runs", "compile_programs",
    "config_doc", "eval_records", "has_training", "layout_of", "load_config", "make_runs",
    "memory_plan", "prefetch_training", "program_args", "resolve_devices", "run_arrays", "run_state",
    "same_config", "save_config", "state_sharding", "state_spec", "train_loop",
]


class TrainingStopped(RuntimeError):
    """Training stopped on a non-finite quantity (the message names it)."""


def _finite_problem(m: dict, runs: list[Run], per_chunk: int) -> str | None:
    for k, v in m.items():
        arr = np.asarray(v, dtype=np.float64)
        bad = ~np.isfinite(arr) if k != "params_finite" else arr < 1
        if np.any(bad):
            r = int(np.argmax(bad))
            what = "a network parameter" if k == "params_finite" else k
            it = int(np.asarray(m["iteration"])[r])
            return (f"non-finite {what} in iterations {it - per_chunk + 1}-{it} "
                    f"(run {runs[r].name})")
    return None


def _records(m: dict, runs: list[Run], extra: list[dict]) -> list[dict]:
    out = []
    for r, run in enumerate(runs):
        rec = {"run": run.name, "seed": run.seed, "task": run.task,
               "method": run.method, "obs_mask": run.obs_mask}
        rec.update({k: float(np.asarray(v)[r]) for k, v in m.items()})
        eps = rec.get("episodes", 0.0)
        rec["episode_return"] = rec["ended_return"] / eps if eps > 0 else float("nan")
        rec.update(extra[r] if extra else {})
        out.append(rec)
    return out


def _copy(tree):
    """A device copy (the next chunk donates, and so frees, the arrays of its state)."""
    return jax.tree_util.tree_map(jnp.copy, tree)


def _show(records: list[dict], sigma_h2: float) -> dict:
    def mean(k):
        vals = [r[k] for r in records if k in r and math.isfinite(r[k])]
        return float(np.mean(vals)) if vals else float("nan")

    # ret: mean return of the episodes that ended in this chunk; left out when none ended
    # (a run shorter than one episode per env never ends one), so the bar keeps the last.
    fields = {"rew": mean("reward")}
    if math.isfinite(ret := mean("episode_return")):
        fields["ret"] = ret
    fields.update({"alpha": mean("alpha"), "var_pi": mean("var_pi"), "var_h": sigma_h2})
    hot = [r["alpha_max"] for r in records if math.isfinite(r.get("alpha_max", math.nan))]
    if hot and max(hot) > 10.0 * fields["alpha"]:  # one member's temperature runs away
        fields["alpha_max"] = max(hot)
    if "eval_rmse_position" in records[0]:
        fields["eval_ret"] = mean("eval_return")
        fields["rmse_x"] = mean("eval_rmse_position")
    return fields


class TrainResult(NamedTuple):
    state: TrainState
    program: Program
    interrupted: bool
    records: list[dict]


def train_loop(cfg: TrainConfig, runs: list[Run], out_dir: str, resume: bool = False,
               progress: bool | None = None, max_chunks: int | None = None,
               log=print, devices: int | None = None, layout: str = "auto") -> TrainResult:
    """Train all ``runs`` to ``cfg.total_steps`` (or ``max_chunks`` more chunks) on
    ``devices`` devices (default: all), laid out as ``layout`` (see :func:`layout_of`)."""
    ahead: dict[str, Ahead] = {}  # programs compiling in the background
    try:
        return _train_loop(cfg, runs, out_dir, resume, progress, max_chunks, log, devices,
                           layout, ahead)
    finally:  # however it ends, no XLA compile is left running
        for a in ahead.values():
            a.settle()


def _train_loop(cfg, runs, out_dir, resume, progress, max_chunks, log, devices, layout,
                ahead: dict) -> TrainResult:
    on = xla_options.compile_ahead()  # a bad HLMC_COMPILE_AHEAD fails before any file
    prog, ckpt, ts, meta = _start(cfg, runs, out_dir, resume, log, devices, layout,
                                  ahead if on else None)
    sz = prog.trainer.sizes
    done_chunks = int(np.asarray(ts.iteration)[0]) // cfg.iters_per_chunk
    todo = sz.chunks - done_chunks if max_chunks is None else min(max_chunks,
                                                                  sz.chunks - done_chunks)
    records: list[dict] = []
    jsonl = JsonlLogger(os.path.join(out_dir, "metrics.jsonl"))
    tb = TensorBoardLogger(os.path.join(out_dir, "tb"))
    per_chunk = cfg.iters_per_chunk * sz.steps_per_iter * len(runs)
    bar = Progress(sz.chunks * per_chunk, desc=f"{cfg.method}", disable=(
        None if progress is None else not progress), initial=done_chunks * per_chunk)
    t0, interrupted = time.monotonic(), False
    started = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime())  # marks this invocation
    if on and todo > 0 and "chunk" not in ahead:
        ahead["chunk"] = _chunk_ahead(prog)
    chunks = range(done_chunks, done_chunks + todo)
    if on and any(_eval_due(c, cfg) for c in chunks):
        ahead["evaluate"] = Ahead.evaluation(prog, ts, cfg.eval_batch)  # a drain waits
    run_chunk = ahead.get("chunk", prog.chunk)
    evaluate = ahead.get("evaluate") if cfg.eval_batch == 1 else None
    pend = PendingEvals(prog, cfg.eval_batch, ahead.get("evaluate") if cfg.eval_batch > 1
                         else None)
    # eval_in_chunk: the chunks waiting for their evaluation lanes (a resumed training's
    # from its checkpoint)
    lanes = LaneEvals.from_meta(prog, meta, ahead.get("evaluate")) if cfg.eval_in_chunk else None

    def emit(c: int, m: dict, evals: list[dict], wall: float, advance: bool = True,
             when: str | None = None) -> None:
        """Write chunk c's records (of the invocation started ``when``, default this one);
        the bar advances unless it did when the chunk ended."""
        recs = _records(m, runs, evals)
        for rec in recs:
            rec.update(chunk=c + 1, wall_s=wall, started=when or started)
            if not is_primary():
                continue
            jsonl.log(rec)
            tb.log(int(rec["env_steps"]), {f"{rec['run']}/{k}": v for k, v in rec.items()
                                           if isinstance(v, float) and math.isfinite(v)})
        records.extend(recs)
        bar.update(per_chunk if advance else 0, **_show(recs, cfg.sigma_h2),
                   devices=prog.devices)

    def drain(ts):
        if lanes is not None:
            ts = lanes.finish(ts)
            emit_ready(lanes.ready(), last=True)
            return ts
        ts, done = pend.drain(ts)
        emit_ready(done, last=True)
        return ts

    def emit_ready(done: list[tuple], last: bool = False) -> None:
        """Write the records of chunks whose evaluations came; ``last``: the last one's
        wall_s counts the evaluations that just ran, as eval_batch 1's counts its own."""
        if done and last:
            done[-1] = (*done[-1][:3], time.monotonic() - t0, *done[-1][4:])
        for item in done:
            emit(*item[:4], advance=False, when=item[4] if len(item) > 4 else None)

    def show(m: dict) -> None:
        bar.update(per_chunk, **_show(_records(m, runs, []), cfg.sigma_h2),
                   devices=prog.devices)  # the evaluation fields come with the records

    try:
        for c in chunks:
            ts, m = run_chunk(ts)  # donates the state it is given
            lane = m.pop("eval_lanes", None)  # an earlier chunk's evaluation, if one ended
            m = jax.device_get(m)
            if lane is not None:
                ts = lanes.take(ts, lane)
            problem = _finite_problem(m, runs, cfg.iters_per_chunk)
            if problem:
                ts = drain(ts)  # the chunks before it keep their evaluations
                last = ckpt.latest()
                raise TrainingStopped(f"training stopped: {problem}; last good checkpoint: "
                                      f"{last or 'none written yet'}")
            due = _eval_due(c, cfg)
            save = (c + 1) % cfg.checkpoint_every == 0 or c + 1 == sz.chunks
            if lanes is not None:
                lanes.add(c, m, time.monotonic() - t0, started, due)
                show(m)
                if c + 1 == done_chunks + todo:  # the last chunk: finish the evaluations
                    ts = drain(ts)
                emit_ready(lanes.ready())
            elif cfg.eval_batch == 1:
                evals = eval_records(prog, ts, evaluate) if due else []
                if evals:
                    ts = prog.keep_best(ts, selection_scores(evals))
                emit(c, m, evals, time.monotonic() - t0)
            else:
                pend.add(c, m, time.monotonic() - t0, _copy(raw_actor(ts)) if due
                         else None)
                show(m)
                if pend.full() or save or c + 1 == done_chunks + todo:
                    ts = drain(ts)
            if save:  # with the lanes, the chunks waiting for them are in the metadata
                _save(ckpt, ts, {"chunk": c + 1, **(lanes.meta() if lanes else {})})
    except KeyboardInterrupt:
        interrupted = True
        waiting = lanes.items if lanes is not None else pend.items
        ts = _on_interrupt(ts, ckpt, bar, out_dir, drain if waiting else None,
                           lanes.meta() if lanes is not None else {})
    finally:
        bar.close()
        jsonl.close()
        tb.close()
    return TrainResult(ts, prog, interrupted, records)


def prefetch_training(cfg: TrainConfig, runs: list[Run], devices: int | None = None,
                      layout: str = "auto") -> None:
    """Start compiling the init and chunk of a training of ``cfg`` and ``runs`` now, in
    background threads, for a :func:`train_loop` of them started later, which takes them
    instead of compiling (e.g. the next of several trainings, while this one runs);
    nothing with compile-ahead off (``HLMC_COMPILE_AHEAD=0``)."""
    if xla_options.compile_ahead():
        prefetch(build_program(cfg, runs, devices, layout), ("init", "chunk"))


def _chunk_ahead(prog: Program) -> Ahead:
    """The chunk's compile: the one :func:`prefetch_training` started, else a new one."""
    return take(prog, "chunk") or Ahead(prog.chunk, (state_spec(prog),), "chunk")


def _start(cfg, runs, out_dir, resume, log, devices, layout, ahead: dict | None):
    """(program, checkpoint manager, state, the checkpoint's metadata or {}): the state
    initialized, or restored from ``out_dir``'s checkpoints when resuming; a new training's
    config.json written. With
    ``ahead`` (compile-ahead on), the chunk compiles in the background while init compiles
    and runs (a resumed training may have nothing left to do: its chunk's compile is
    started by the caller, after the restore)."""
    os.makedirs(out_dir, exist_ok=True)
    if not resume and has_training(out_dir):
        raise FileExistsError(f"{out_dir} already holds a training (checkpoints/): resume it "
                              f"with --resume {out_dir} or choose another --out")
    prog = build_program(cfg, runs, devices, layout)
    log(f"memory: {memory_plan(prog)}")
    log(f"devices: {prog.devices} x {jax.devices()[0].device_kind} (layout {prog.layout}); "
        f"runs: {len(runs)}; "
        f"method {cfg.method}, M={prog.trainer.sizes.members}, {cfg.num_envs} envs")
    ckpt = CheckpointManager(os.path.join(out_dir, "checkpoints"), keep=3,
                             exclude=() if cfg.checkpoint_buffer else ("buffer",))
    if ahead is not None and not resume:
        ahead["chunk"] = _chunk_ahead(prog)
    # a prefetched init (prefetch_training) is compiled already; else the jitted one
    init = (take(prog, "init") if ahead is not None else None) or prog.init
    ts, meta = init(), {}
    if resume:
        restored = ckpt.restore(ts)
        if restored is None:
            raise FileNotFoundError(f"nothing to resume in {out_dir}/checkpoints")
        ts, meta = restored
        ts = jax.device_put(ts, prog.sharding)
        log(f"resumed from iteration {meta['step']}")
    elif is_primary():
        save_config(out_dir, cfg, runs)
    return prog, ckpt, ts, meta


def _on_interrupt(ts, ckpt, bar, out_dir, drain=None, meta: dict | None = None):
    """Ctrl-C (or a job's SIGINT): checkpoint the state (with ``meta``) unless the chunk
    being dispatched had taken it (donated); with ``drain`` (evaluations pending: batched,
    or in the evaluation lanes), evaluate the finished chunks after that checkpoint (a
    kill during them keeps it) and save again."""
    if _deleted(ts):
        bar.write(f"interrupted while a chunk was dispatched: no checkpoint written; "
                  f"the last is {ckpt.latest() or 'none'}; resume with --resume {out_dir}")
        return ts
    path = _save(ckpt, ts, {"interrupted": True, **(meta or {})})
    if drain is not None:
        ts = drain(ts)
        path = _save(ckpt, ts, {"interrupted": True})
    bar.write(f"interrupted: checkpoint written to {path}; resume with --resume {out_dir}")
    return ts


def _eval_due(c: int, cfg: TrainConfig) -> bool:
    """Is chunk ``c`` (0-based) followed by an evaluation?"""
    return (c + 1) % cfg.eval_every == 0


def _deleted(ts: TrainState) -> bool:
    """Whether any of the state's arrays was donated (and so freed) by a program call."""
    return any(getattr(x, "is_deleted", lambda: False)() for x in jax.tree_util.tree_leaves(ts))


def _save(ckpt: CheckpointManager, ts: TrainState, meta: dict) -> str | None:
    """Checkpoint (every process gathers, process 0 writes)."""
    host = host_value(ts)
    if not is_primary():
        return None
    return ckpt.save(int(np.asarray(host.iteration)[0]), host, meta)


def run_state(ts: TrainState, r: int) -> TrainState:
    """Run r of a batched TrainState."""
    return jax.tree_util.tree_map(lambda x: x[r], ts)
