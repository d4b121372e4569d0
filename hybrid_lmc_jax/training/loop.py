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
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import functools
import itertools
import json
import math
import os
import threading
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax import xla_options
from hybrid_lmc_jax.agents.ensemble import stack_members
from hybrid_lmc_jax.distributed import host_value, is_primary
from hybrid_lmc_jax.methods import get_method
from hybrid_lmc_jax.robot import PhysicalParams
from hybrid_lmc_jax.training.checkpoint import (
    CheckpointManager,
    atomic_write_text,
    latest_checkpoint,
    to_jsonable,
)
from hybrid_lmc_jax.training.logs import JsonlLogger, Progress, TensorBoardLogger
from hybrid_lmc_jax.training.memory import check_fits, tree_bytes
from hybrid_lmc_jax.training.trainer import (
    TrainConfig,
    Trainer,
    TrainState,
    eval_summary,
    keep_best,
    keep_best_of,
    make_train,
    phys_range,
    resolved_members,
    selection_score,
    sizes_of,
)


class TrainingStopped(RuntimeError):
    """Training stopped on a non-finite quantity (the message names it)."""


class Run(NamedTuple):
    """One run of a batched program: a seed, a physical case (or range), a task and a
    method. Methods that act and learn alike (sac and sac_lqr, ddpg and ddpg_lqr, bcf and
    hybrid_lmc) differ only in whether the LQR torque is executed, which is data, so
    they share one program; the task is data too (an index into ``cfg.env.tasks``)."""

    name: str
    seed: int
    phys_lo: tuple[float, ...]  # over robot.params.AXES
    phys_hi: tuple[float, ...]
    task: str = ""  # "" -> cfg.env.task
    method: str = ""  # "" -> cfg.method
    obs_mask: str = ""  # "" -> cfg.env.obs_mask (one of cfg.env.obs_masks when given)


def make_runs(cfg: TrainConfig, seeds: int = 1,
              cases: list[tuple[str, PhysicalParams]] | None = None,
              tasks: tuple[str, ...] = (), methods: tuple[str, ...] = (),
              masks: tuple[str, ...] = ()) -> list[Run]:
    """Runs for ``seeds`` seeds (cfg.seed, cfg.seed+1, ...) x ``cases`` (default: the
    config's own case or randomization range) x ``tasks`` x ``methods`` (defaults: the
    config's)."""
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    if cases:
        grid = [(n, p.as_tuple(), p.as_tuple()) for n, p in cases]
    else:
        lo, hi = phys_range(cfg)
        grid = [("", tuple(map(float, lo)), tuple(map(float, hi)))]
    runs = []
    for method, task, mask in itertools.product(methods or ("",), tasks or ("",),
                                                masks or ("",)):
        for name, lo, hi in grid:
            for s in range(seeds):
                seed = cfg.seed + s
                parts = (method, task, mask, name, f"seed{seed}" if seeds > 1 else "")
                label = "_".join(x for x in parts if x) or "run"
                runs.append(Run(label, seed, lo, hi, task or cfg.env.task,
                                method or cfg.method, mask or cfg.env.obs_mask))
    return runs


def check_runs(cfg: TrainConfig, runs: list[Run]) -> None:
    """Every run's method must share the program's learner and fusion; its task must be
    one of the env's tasks."""
    base = get_method(cfg.method)
    tasks = cfg.env.tasks or (cfg.env.task,)
    for r in runs:
        m = get_method(r.method or cfg.method)
        if (m.learner, m.fusion) != (base.learner, base.fusion):
            raise ValueError(f"run {r.name}: method {m.name} cannot share a program with "
                             f"{base.name} (different learner or fusion)")
        if (r.task or cfg.env.task) not in tasks:
            raise ValueError(f"run {r.name}: task {r.task!r} is not one of the env's tasks "
                             f"{tasks}")
        masks = cfg.env.obs_masks or (cfg.env.obs_mask,)
        if (r.obs_mask or cfg.env.obs_mask) not in masks:
            raise ValueError(f"run {r.name}: observation mask {r.obs_mask!r} is not one of "
                             f"the env's {masks}")


def run_arrays(cfg: TrainConfig, runs: list[Run]):
    """(task_id (R,), lqr_on (R,), mask_id (R,)) of the runs."""
    tasks = cfg.env.tasks or (cfg.env.task,)
    masks = cfg.env.obs_masks or (cfg.env.obs_mask,)
    task_id = [tasks.index(r.task or cfg.env.task) for r in runs]
    lqr_on = [float(get_method(r.method or cfg.method).lqr_in_loop) for r in runs]
    mask_id = [masks.index(r.obs_mask or cfg.env.obs_mask) for r in runs]
    return (jnp.asarray(task_id, jnp.int32), jnp.asarray(lqr_on, jnp.float32),
            jnp.asarray(mask_id, jnp.int32))


class Program(NamedTuple):
    trainer: Trainer
    runs: list[Run]
    init: object  # jitted: () -> TrainState batched over runs
    chunk: object  # jitted: TrainState -> (TrainState, metrics)
    evaluate: object  # jitted: TrainState -> eval RunningErrors batched over runs
    devices: int = 1
    sharding: object = None  # the TrainState's shardings (see state_sharding)
    layout: str = "single"  # single, runs, envs or members (see layout_of)
    keep_best: object = None  # jitted: (TrainState, scores (runs,)) -> TrainState
    # jitted: (TrainState, actors stacked (eval_batch, runs, ...)) -> RunningErrors
    # (eval_batch, runs, ...): the evaluation of several chunks' actors in one program
    evaluate_many: object = None
    # jitted: (TrainState, actor (runs, ...), env_steps (runs,), scores (runs,)) -> TrainState
    keep_snapshot: object = None


# Fields that only the host loop reads: programs differing in them compile the same.
_HOST_ONLY = {"total_steps": 1, "eval_every": 1, "checkpoint_every": 1,
              "checkpoint_buffer": True, "eval_batch": 1}


def build_program(cfg: TrainConfig, runs: list[Run], devices: int | None = None,
                  layout: str = "auto") -> Program:
    """The jitted program of ``runs`` (cached: same device config -> same compilation),
    on the first ``devices`` devices (default: all) laid out as ``layout`` (see
    :func:`state_sharding`)."""
    key = dataclasses.replace(cfg, **_HOST_ONLY)
    prog = _build_program(key, tuple(runs), resolve_devices(devices), layout)
    # the cached trainer's whole-run ``train`` was built for the normalized total_steps:
    # the host loop drives chunks itself, so it is dropped here rather than left wrong
    trainer = prog.trainer._replace(config=cfg, sizes=sizes_of(cfg, prog.trainer.env),
                                    train=None)
    return prog._replace(trainer=trainer, runs=list(runs))


def resolve_devices(devices: int | None) -> int:
    n = len(jax.devices())
    if devices is None:
        return n
    if not 1 <= devices <= n:
        raise ValueError(f"--devices {devices}: this machine has {n} device(s)")
    return int(devices)


LAYOUTS = ("auto", "runs", "envs", "members")


def layout_of(n_dev: int, n_runs: int, num_envs: int, members: int = 1,
              layout: str = "auto") -> str:
    """``single`` (one device), ``runs`` (runs split across devices), ``envs`` (each
    run's envs and minibatches split across devices) or ``members`` (each run's ensemble
    members split across devices); ``auto`` picks runs, else envs. See
    :func:`state_sharding`. ValueError (one line) when ``n_dev`` does not divide the axis."""
    if layout not in LAYOUTS + ("single",):
        raise ValueError(f"--layout {layout!r}: choose one of {', '.join(LAYOUTS)}")
    if n_dev == 1:
        return "single"
    sizes = {"runs": ("runs", n_runs), "envs": ("envs per run", num_envs),
             "members": ("ensemble members", members)}
    if layout == "auto":
        if n_runs % n_dev == 0:
            return "runs"
        if num_envs % n_dev:
            raise ValueError(f"--devices {n_dev} must divide the number of runs ({n_runs}) "
                             f"or of envs per run ({num_envs})")
        return "envs"
    what, n = sizes[layout]
    if n % n_dev:
        raise ValueError(f"--layout {layout}: --devices {n_dev} must divide the number of "
                         f"{what} ({n})")
    return layout


def _mesh(n_dev: int):
    return jax.sharding.Mesh(np.asarray(jax.devices()[:n_dev]), ("d",))


def state_sharding(shapes: TrainState, n_dev: int, n_runs: int, num_envs: int,
                   members: int = 1, layout: str = "auto"):
    """How a TrainState (batched over runs) is laid out on ``n_dev`` devices.

    Runs (seeds x cases x tasks) are independent: when ``n_dev`` divides their number,
    each device trains its share of runs and no data crosses devices. Otherwise the envs
    of every run are split along the env axis (``n_dev`` must divide ``num_envs``), the
    replay buffer's slots too when ``n_dev`` divides its capacity (each device holds
    1/n_dev of the replay data), and everything else is replicated; XLA's partitioner
    inserts the collectives where sampling and the updates need data from every device,
    so the same global batch gives the same result on 1 or N devices (up to float
    reassociation).

    ``members`` (asked for, never automatic) places each run's ensemble members on
    different devices: every agent leaf with the member axis (parameters, optimizer
    states, temperatures) is split along it, so each device updates its members on their
    own minibatches; envs (when ``n_dev`` divides them) and the replay buffer are split
    as in ``envs``. The fusion of eqs. (3)-(5) needs every member's output, and XLA
    gathers it across devices.
    """
    layout = layout_of(n_dev, n_runs, num_envs, members, layout)
    mesh = _mesh(n_dev)
    P = jax.sharding.PartitionSpec

    def named(spec):
        return jax.sharding.NamedSharding(mesh, spec)

    if layout in ("single", "runs"):
        return jax.tree_util.tree_map(lambda _: named(P("d") if n_dev > 1 else P()), shapes)
    rep = jax.tree_util.tree_map(lambda _: named(P()), shapes)
    per_env = named(P(None, "d"))
    if layout == "members" and num_envs % n_dev:
        per_env = named(P())

    def per_member(leaf):
        on_axis = leaf.ndim >= 2 and leaf.shape[1] == members
        return named(P(None, "d") if on_axis else P())

    agent = (jax.tree_util.tree_map(per_member, shapes.agent) if layout == "members"
             else rep.agent)
    capacity = shapes.buffer.capacity_of_runs
    per_slot = named(P(None, "d") if capacity % n_dev == 0 else P())
    buffer = rep.buffer.replace(data=jax.tree_util.tree_map(lambda _: per_slot,
                                                            shapes.buffer.data))
    return rep.replace(
        agent=agent, buffer=buffer,
        env_state=jax.tree_util.tree_map(lambda _: per_env, shapes.env_state),
        ep_return=per_env, ep_length=per_env)


def _batch_sharding(layout: str, n_dev: int, batch_size: int):
    """Sharding of the sampled minibatches (G, M, B, ...): along B when the envs are split
    (data parallelism), along M when the members are; None otherwise."""
    P = jax.sharding.PartitionSpec
    if layout == "envs" and batch_size % n_dev == 0:
        return jax.sharding.NamedSharding(_mesh(n_dev), P(None, None, "d"))
    if layout == "members":
        return jax.sharding.NamedSharding(_mesh(n_dev), P(None, "d"))
    return None


@functools.lru_cache(maxsize=8)
def _build_program(cfg: TrainConfig, runs: tuple[Run, ...], n_dev: int = 1,
                   layout: str = "auto") -> Program:
    check_runs(cfg, list(runs))
    opts = xla_options.checked()  # a bad HLMC_XLA_OPTIONS fails before any tracing
    members = resolved_members(cfg)
    layout = layout_of(n_dev, len(runs), cfg.num_envs, members, layout)
    tr = make_train(cfg, _batch_sharding(layout, n_dev, cfg.batch_size))
    keys = jnp.stack([jax.random.PRNGKey(r.seed) for r in runs])
    lo = jnp.asarray([r.phys_lo for r in runs], jnp.float32)
    hi = jnp.asarray([r.phys_hi for r in runs], jnp.float32)
    task_id, lqr_on, mask_id = run_arrays(cfg, list(runs))
    eval_keys = jnp.stack([jax.random.PRNGKey(10_000 + r.seed) for r in runs])

    def init_fn():
        return jax.vmap(tr.init)(keys, lo, hi, task_id, lqr_on, mask_id)

    sharding = state_sharding(jax.eval_shape(init_fn), n_dev, len(runs), cfg.num_envs,
                              members, layout)
    init = jax.jit(init_fn, out_shardings=sharding, compiler_options=opts)
    # chunk and keep donate their TrainState: its buffers become the result's, so a
    # training holds one state (not the old and the new) and the replay buffer is
    # updated in place; the caller must not use the state it passed in
    chunk = jax.jit(jax.vmap(tr.chunk), in_shardings=(sharding,),
                    out_shardings=(sharding, None), donate_argnums=0, compiler_options=opts)
    ev = jax.vmap(tr.evaluate)
    evaluate = jax.jit(lambda ts: ev(ts.agent.actor_params, ts.phys_lo, ts.phys_hi,
                                     ts.task_id, ts.lqr_on, ts.mask_id, eval_keys),
                       in_shardings=(sharding,), compiler_options=opts)
    keep = jax.jit(jax.vmap(keep_best), in_shardings=(sharding, None), out_shardings=sharding,
                   donate_argnums=0, compiler_options=opts)
    ev_many = jax.vmap(ev, in_axes=(0,) + (None,) * 6)  # over the kept actors
    evaluate_many = jax.jit(lambda ts, actors: ev_many(
        actors, ts.phys_lo, ts.phys_hi, ts.task_id, ts.lqr_on, ts.mask_id, eval_keys),
        in_shardings=(sharding, None), compiler_options=opts)
    keep_snapshot = jax.jit(jax.vmap(keep_best_of), in_shardings=(sharding, None, None, None),
                            out_shardings=sharding, donate_argnums=0, compiler_options=opts)
    return Program(tr, list(runs), init, chunk, evaluate, n_dev, sharding, layout, keep,
                   evaluate_many, keep_snapshot)


def state_spec(prog: Program):
    """The TrainState's shapes, dtypes and shardings, without allocating it."""
    return jax.tree_util.tree_map(
        lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh),
        jax.eval_shape(prog.init), prog.sharding)


def program_args(prog: Program, name: str) -> tuple:
    """The abstract arguments of program ``name``: ``init`` (none), ``chunk`` or
    ``evaluate`` (the state)."""
    if name == "init":
        return ()
    if name in ("chunk", "evaluate"):
        return (state_spec(prog),)
    raise ValueError(f"no program {name!r}")


def compile_programs(prog: Program, names: tuple[str, ...], concurrent: bool = True
                     ) -> dict[str, tuple[object, float]]:
    """{name: (compiled, seconds from its trace to its executable)} for the Program's
    ``names``, compiled ahead of time: with ``concurrent`` all at once, each in its own
    thread (:class:`_Ahead`), else one after the other."""
    ahead = {}
    for name in names:
        ahead[name] = _Ahead(getattr(prog, name), program_args(prog, name), name)
        if not concurrent:
            ahead[name].settle()
    return {name: (a.result(), a.seconds) for name, a in ahead.items()}


def memory_plan(prog: Program) -> str:
    """Check, before anything is allocated, that the runs' state fits the device."""
    shapes = jax.eval_shape(prog.init)
    items = {"replay buffer": tree_bytes(shapes.buffer), "agents": tree_bytes(shapes.agent),
             "env states": tree_bytes(shapes.env_state)}
    return check_fits(items)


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


def _eval_records(prog: Program, ts, evaluate=None) -> list[dict]:
    """Per run, the evaluation summary of ``ts`` (``evaluate``: a compiled
    ``prog.evaluate``, e.g. an :class:`_Ahead`)."""
    return _run_summaries(prog, jax.device_get((evaluate or prog.evaluate)(ts)))


def _run_summaries(prog: Program, acc) -> list[dict]:
    """Per run, the summary of an evaluation's accumulators (leaves batched over runs)."""
    return [eval_summary(jax.tree_util.tree_map(lambda x, r=r: x[r], acc), prog.trainer.env)
            for r in range(len(prog.runs))]


def _scores(evals: list[dict]) -> np.ndarray:
    """Per run, the selection score of its evaluation (lower is better)."""
    return np.asarray([selection_score(e["eval_rmse_position"], e["eval_fell"])
                       for e in evals], np.float32)


def _copy(tree):
    """A device copy (the next chunk donates, and so frees, the arrays of its state)."""
    return jax.tree_util.tree_map(jnp.copy, tree)


def _spec(tree):
    """The arrays' shapes, dtypes and shardings: what lowering needs, not their data."""
    return jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), tree)


class _Ahead:
    """A jitted program traced and compiled in a background thread; calling it waits for
    the compile, then runs the compiled program. XLA releases Python's lock while it
    compiles, so other programs compile meanwhile, and the device runs chunks while the
    host waits for them (on a 16-core H200 host, init + chunk + evaluate compiled
    together took 35.5 s against 54.9 s one after the other, gpu_h200/compile_options.md).
    A training that stops before it needs the program waits for the compile
    (:meth:`settle`) rather than exit while XLA compiles: a compile on the main thread
    held a Ctrl-C until it finished too."""

    def __init__(self, jitted, args: tuple, name: str):
        self._future: cf.Future = cf.Future()
        self.seconds = 0.0  # from the start of its trace to its executable
        if not hasattr(jitted, "lower"):  # not jitted (a wrapped program): run as it is
            self._future.set_result(jitted)
            return
        t = time.perf_counter()

        def work():
            try:
                compiled = jitted.lower(*args).compile()
                self.seconds = time.perf_counter() - t
                self._future.set_result(compiled)
            except BaseException as e:  # raised where the program is called
                self._future.set_exception(e)

        threading.Thread(target=work, name=f"hlmc-compile-{name}", daemon=True).start()

    @classmethod
    def evaluation(cls, prog: Program, ts, size: int = 1) -> _Ahead:
        """``evaluate``, or ``evaluate_many`` of ``size`` actors stacked as
        :class:`_PendingEvals` stacks them, for states like ``ts``."""
        if size == 1:
            return cls(prog.evaluate, (_spec(ts),), "evaluate")
        actors = _spec(stack_members([ts.agent.actor_params] * size))
        return cls(prog.evaluate_many, (_spec(ts), actors), "evaluate_many")

    def result(self):
        """The compiled program (waits for its compile; raises what the compile raised)."""
        return self._future.result()

    def __call__(self, *args):
        return self.result()(*args)

    def settle(self) -> None:
        """Wait for the compile to end, whatever its outcome (a Ctrl-C included)."""
        while True:
            try:
                cf.wait([self._future])
                return
            except KeyboardInterrupt:
                continue


class _PendingEvals:
    """Chunks whose records wait for a batched evaluation (``TrainConfig.eval_batch``):
    the actor of each evaluated chunk is copied when the chunk ends, and
    :meth:`drain` evaluates the kept actors in one ``evaluate_many`` call (padded to
    ``size`` with the last, so one compilation serves every batch), keeps the best of
    them in order, and returns each chunk with its evaluations."""

    def __init__(self, prog: Program, size: int, run: _Ahead | None = None):
        """``run``: the batched evaluation compiled ahead (made on first use if None)."""
        self.prog, self.size, self.items, self.run = prog, size, [], run

    def add(self, c: int, m: dict, wall: float, actor=None) -> None:
        self.items.append((c, m, wall, actor))

    def full(self) -> bool:
        return sum(a is not None for *_, a in self.items) >= self.size

    def drain(self, ts):
        """(ts with the best kept actor, [(chunk, metrics, wall, evals) in order])."""
        actors = [a for *_, a in self.items if a is not None]
        evals = iter(self._evaluate(ts, actors) if actors else [])
        out = []
        for c, m, wall, actor in self.items:
            ev = next(evals) if actor is not None else []
            if ev:
                ts = self.prog.keep_snapshot(ts, actor, np.asarray(m["env_steps"]),
                                             _scores(ev))
            out.append((c, m, ev, wall))
        self.items = []
        return ts, out


    def _evaluate(self, ts, actors: list) -> list[list[dict]]:
        """Per kept actor, per run, the evaluation summary (one batched call)."""
        if self.run is None:
            self.run = _Ahead.evaluation(self.prog, ts, self.size)
        padded = actors + [actors[-1]] * (self.size - len(actors))
        acc = jax.device_get(self.run(ts, stack_members(padded)))
        return [_run_summaries(self.prog, jax.tree_util.tree_map(lambda x, k=k: x[k], acc))
                for k in range(len(actors))]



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


def config_doc(cfg: TrainConfig, runs: list[Run]) -> dict:
    """The JSON document of config.json for ``cfg`` and ``runs``."""
    return {"train_config": to_jsonable(dataclasses.asdict(cfg)),
            "runs": [r._asdict() for r in runs]}


def save_config(out_dir: str, cfg: TrainConfig, runs: list[Run]) -> None:
    doc = config_doc(cfg, runs)
    atomic_write_text(os.path.join(out_dir, "config.json"), json.dumps(doc, indent=2) + "\n")


def has_training(out_dir: str) -> bool:
    """Does ``out_dir`` hold checkpoints of a training?"""
    return latest_checkpoint(os.path.join(out_dir, "checkpoints")) is not None


def same_config(out_dir: str, cfg: TrainConfig, runs: list[Run]) -> bool:
    """Does ``out_dir`` hold a training of exactly ``cfg`` and ``runs`` (its config.json)?"""
    try:
        with open(os.path.join(out_dir, "config.json")) as f:
            have = json.load(f)
    except (OSError, ValueError):
        return False
    return have == json.loads(json.dumps(config_doc(cfg, runs)))


def _axes(values) -> tuple[float, ...]:
    """A run's parameter bound over robot.params.AXES; one written before torso_com_x
    was a parameter (4 numbers) ran on the wip plant, whose offset is 0."""
    values = tuple(float(v) for v in values)
    return values + (0.0,) if len(values) == 4 else values


def load_config(out_dir: str) -> tuple[TrainConfig, list[Run]]:
    """The TrainConfig and runs of a training directory (its config.json). Raises
    FileNotFoundError (no config.json) or ValueError/KeyError/TypeError (unreadable)."""
    from hybrid_lmc_jax.training.configio import train_config_from_dict

    with open(os.path.join(out_dir, "config.json")) as f:
        doc = json.load(f)
    cfg = train_config_from_dict(doc["train_config"])
    runs = [Run(r["name"], int(r["seed"]), _axes(r["phys_lo"]), _axes(r["phys_hi"]),
                r.get("task", cfg.env.task), r.get("method", cfg.method),
                r.get("obs_mask", cfg.env.obs_mask))
            for r in doc["runs"]]
    return cfg, runs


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
    ahead: dict[str, _Ahead] = {}  # programs compiling in the background
    try:
        return _train_loop(cfg, runs, out_dir, resume, progress, max_chunks, log, devices,
                           layout, ahead)
    finally:  # however it ends, no XLA compile is left running
        for a in ahead.values():
            a.settle()


def _train_loop(cfg, runs, out_dir, resume, progress, max_chunks, log, devices, layout,
                ahead: dict) -> TrainResult:
    on = xla_options.compile_ahead()  # a bad HLMC_COMPILE_AHEAD fails before any file
    prog, ckpt, ts = _start(cfg, runs, out_dir, resume, log, devices, layout,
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
        ahead["chunk"] = _Ahead(prog.chunk, (state_spec(prog),), "chunk")
    chunks = range(done_chunks, done_chunks + todo)
    if on and any(_eval_due(c, cfg) for c in chunks):
        ahead["evaluate"] = _Ahead.evaluation(prog, ts, cfg.eval_batch)  # a drain waits
    run_chunk = ahead.get("chunk", prog.chunk)
    evaluate = ahead.get("evaluate") if cfg.eval_batch == 1 else None
    pend = _PendingEvals(prog, cfg.eval_batch, ahead.get("evaluate") if cfg.eval_batch > 1
                         else None)

    def emit(c: int, m: dict, evals: list[dict], wall: float, advance: bool = True) -> None:
        """Write chunk c's records; the bar advances unless it did when the chunk ended."""
        recs = _records(m, runs, evals)
        for rec in recs:
            rec.update(chunk=c + 1, wall_s=wall, started=started)
            if not is_primary():
                continue
            jsonl.log(rec)
            tb.log(int(rec["env_steps"]), {f"{rec['run']}/{k}": v for k, v in rec.items()
                                           if isinstance(v, float) and math.isfinite(v)})
        records.extend(recs)
        bar.update(per_chunk if advance else 0, **_show(recs, cfg.sigma_h2),
                   devices=prog.devices)

    def drain(ts):
        ts, done = pend.drain(ts)
        if done:  # the last chunk's wall_s counts the batch's evaluations, as eval_batch 1's
            done[-1] = (*done[-1][:3], time.monotonic() - t0)  # counts its own
        for item in done:
            emit(*item, advance=False)
        return ts

    try:
        for c in chunks:
            ts, m = run_chunk(ts)  # donates the state it is given
            m = jax.device_get(m)
            problem = _finite_problem(m, runs, cfg.iters_per_chunk)
            if problem:
                ts = drain(ts)  # the chunks before it keep their evaluations
                last = ckpt.latest()
                raise TrainingStopped(f"training stopped: {problem}; last good checkpoint: "
                                      f"{last or 'none written yet'}")
            due = _eval_due(c, cfg)
            save = (c + 1) % cfg.checkpoint_every == 0 or c + 1 == sz.chunks
            if cfg.eval_batch == 1:
                evals = _eval_records(prog, ts, evaluate) if due else []
                if evals:
                    ts = prog.keep_best(ts, _scores(evals))
                emit(c, m, evals, time.monotonic() - t0)
            else:
                pend.add(c, m, time.monotonic() - t0, _copy(ts.agent.actor_params) if due
                         else None)
                bar.update(per_chunk, **_show(_records(m, runs, []), cfg.sigma_h2),
                           devices=prog.devices)  # the evaluation fields come with drain
                if pend.full() or save or c + 1 == done_chunks + todo:
                    ts = drain(ts)
            if save:
                _save(ckpt, ts, {"chunk": c + 1})
    except KeyboardInterrupt:
        interrupted = True
        ts = _on_interrupt(ts, ckpt, bar, out_dir, drain if pend.items else None)
    finally:
        bar.close()
        jsonl.close()
        tb.close()
    return TrainResult(ts, prog, interrupted, records)


def _start(cfg, runs, out_dir, resume, log, devices, layout, ahead: dict | None):
    """(program, checkpoint manager, state): the state initialized, or restored from
    ``out_dir``'s checkpoints when resuming; a new training's config.json written. With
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
        ahead["chunk"] = _Ahead(prog.chunk, (state_spec(prog),), "chunk")
    ts = prog.init()
    if resume:
        restored = ckpt.restore(ts)
        if restored is None:
            raise FileNotFoundError(f"nothing to resume in {out_dir}/checkpoints")
        ts, meta = restored
        ts = jax.device_put(ts, prog.sharding)
        log(f"resumed from iteration {meta['step']}")
    elif is_primary():
        save_config(out_dir, cfg, runs)
    return prog, ckpt, ts


def _on_interrupt(ts, ckpt, bar, out_dir, drain=None):
    """Ctrl-C (or a job's SIGINT): checkpoint the state unless the chunk being dispatched
    had taken it (donated); with ``drain`` (batched evaluations pending), evaluate the
    finished chunks after that checkpoint (a kill during them keeps it) and save again."""
    if _deleted(ts):
        bar.write(f"interrupted while a chunk was dispatched: no checkpoint written; "
                  f"the last is {ckpt.latest() or 'none'}; resume with --resume {out_dir}")
        return ts
    path = _save(ckpt, ts, {"interrupted": True})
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
