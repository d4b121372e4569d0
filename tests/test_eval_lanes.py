"""The evaluation stepped inside the training (``TrainConfig.eval_in_chunk``, issue 28 goal
3): each evaluated chunk's actor is evaluated by extra env lanes of the following chunks.
Its numbers are those of ``Trainer.evaluate`` on the same actor, the training and the best
model are those of the evaluation after each chunk, the training's end finishes the
evaluations in flight, and a resumed training loses none of them."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.agents import SACConfig
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.training import loop
from hybrid_lmc_jax.training.eval_lanes import schedule_of
from hybrid_lmc_jax.training.pending_evals import run_summaries
from hybrid_lmc_jax.training.selection import raw_actor
from hybrid_lmc_jax.training.trainer import TrainConfig

# 50-tick evaluations, 4 collection ticks a chunk: 2 evaluation ticks per collection tick
# (one with the training envs, one alone) so that one ends within 7 chunks; 10 chunks, so
# the first 3 evaluations end inside the training and the last 7 at its end
OFF = TrainConfig(
    method="hybrid_lmc", env=EnvConfig(task="balance", episode_time=0.5), num_envs=4,
    members=2, total_steps=4 * 2 * 2 * 10, collect_steps=2, grad_steps=2, batch_size=16,
    buffer_size=2_000, warmup_steps=8, iters_per_chunk=2, eval_trials=2,
    checkpoint_every=100, sac=SACConfig(hidden=(16, 16)))
ON = dataclasses.replace(OFF, eval_in_chunk=True)
SEEDS = 2  # runs vmapped in one program
EVAL_KEYS = ("eval_return", "eval_rmse_position", "eval_rmse_velocity", "eval_rmse_pitch",
             "eval_fell", "eval_w", "eval_var_pi", "eval_tau_phi_mean",
             "eval_reward_improving")


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _train(cfg, out, **kw):
    return loop.train_loop(cfg, loop.make_runs(cfg, SEEDS), str(out), progress=False,
                           log=lambda s: None, **kw)


def _same_evaluations(a: list[dict], b: list[dict]) -> None:
    assert [(r["chunk"], r["run"]) for r in a] == [(r["chunk"], r["run"]) for r in b]
    for x, y in zip(a, b, strict=True):
        for k in EVAL_KEYS:
            np.testing.assert_allclose(y[k], x[k], rtol=1e-4, atol=1e-6, err_msg=k)


def _close(a, b, rtol=1e-4):
    """Trees equal to float32 rounding: the lanes make the env step a wider vmap, whose
    vectorized code rounds some training numbers an ulp apart (not bitwise on a CPU)."""
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        np.testing.assert_allclose(y, x, rtol=rtol, atol=1e-6)


@pytest.fixture(scope="module")
def off_run(tmp_path_factory):
    return _train(OFF, tmp_path_factory.mktemp("off") / "run")


@pytest.fixture(scope="module")
def on_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("on") / "run"


@pytest.fixture(scope="module")
def on_run(on_dir):
    return _train(ON, on_dir)


def test_the_schedule_bounds_the_chunks_an_evaluation_spans():
    assert schedule_of(2, 2, 1, 50) == (4, 2, 8, 7, 7)  # ON's: 2 ticks a collection tick
    gpu = schedule_of(100, 1, 1, 1000)  # the fast preset: one a collection tick
    assert (gpu.per_iter, gpu.shared, gpu.chunks, gpu.slots) == (1, 1, 10, 10)
    cpu = schedule_of(125, 4, 1, 1000)  # 125 iterations of 4 ticks a chunk
    assert (cpu.per_iter, cpu.chunks, cpu.slots) == (4, 2, 2)
    assert schedule_of(100, 1, 3, 1000).slots == 4  # every 3rd chunk evaluated
    assert schedule_of(1, 1, 1, 1000).chunks <= 10


@pytest.mark.parametrize("cfg", [ON, dataclasses.replace(ON, method="sac", members=None,
                                                         normalize_obs=True)],
                         ids=["hybrid_lmc", "sac_normalized"])
def test_lane_evaluations_equal_evaluate_on_the_same_actor(cfg):
    """Chunk by chunk: the evaluation that ends in a chunk is the one of the actor of the
    chunk it names (copied when that chunk ended: on raw observations, the normalisation
    folded in), and its sums are ``Trainer.evaluate``'s on that actor, to float32
    rounding; a method without fusion has no fusion signals there either."""
    runs = loop.make_runs(cfg, SEEDS)
    prog = loop.build_program(cfg, runs)
    tr = prog.trainer
    keys = jnp.stack([jax.random.PRNGKey(10_000 + r.seed) for r in runs])
    evaluate = jax.jit(lambda ts, actor: tr.evaluate(
        actor, ts.phys_lo, ts.phys_hi, ts.task_id, ts.lqr_on, ts.mask_id, keys))
    ts, actors, ended = prog.init(), {}, []
    for c in range(tr.sizes.chunks):
        ts, m = prog.chunk(ts)
        actors[c] = jax.tree_util.tree_map(jnp.copy, raw_actor(ts))
        lane = m["eval_lanes"]
        if not bool(lane.done[0]):
            continue
        k = int(lane.chunk[0])
        ended.append((c, k))
        assert np.all(np.asarray(lane.env_steps) == (k + 1) * cfg.iters_per_chunk * 8)
        assert all(np.array_equal(a, b) for a, b in zip(_leaves(lane.actor),
                                                        _leaves(actors[k]), strict=True))
        want = run_summaries(prog, jax.device_get(evaluate(ts, actors[k])))
        got = run_summaries(prog, jax.device_get(lane.acc))
        for w, g in zip(want, got, strict=True):
            assert w.keys() == g.keys()
            for name in w:
                np.testing.assert_allclose(g[name], w[name], rtol=2e-5, atol=1e-6,
                                           err_msg=name)
    assert ended == [(7, 0), (8, 1), (9, 2)]  # 7 chunks after each, one a chunk


def test_in_chunk_evaluations_give_the_records_and_best_model_of_evaluating_after_chunks(
        off_run, on_run, on_dir):
    """The same training, every chunk's evaluation (the last 7 finished at the end,
    without training), the same best model; metrics.jsonl one line per chunk and run."""
    on = on_run
    _close(off_run.state.agent, on.state.agent)  # the lanes leave the training as it was
    assert [r["chunk"] for r in on.records] == [c for c in range(1, 11) for _ in range(SEEDS)]
    _same_evaluations(off_run.records, on.records)
    np.testing.assert_array_equal(on.state.best_env_steps, off_run.state.best_env_steps)
    np.testing.assert_allclose(on.state.best_score, off_run.state.best_score, rtol=1e-4)
    _close(off_run.state.best_actor, on.state.best_actor)
    assert not np.any(np.asarray(on.state.eval_lanes.left))  # none left in flight
    lines = open(on_dir / "metrics.jsonl").read().splitlines()
    assert len(lines) == 10 * SEEDS
    walls = [json.loads(x)["wall_s"] for x in lines]
    assert walls == sorted(walls)
    assert json.load(open(on_dir / "config.json"))["train_config"]["eval_in_chunk"]


def test_a_checkpoint_keeps_the_evaluations_in_flight_and_a_resume_writes_them(
        tmp_path, on_run):
    """A checkpoint at chunk 4 holds 4 evaluations in flight (in the state) and their
    chunks' records (in its metadata); the invocation goes on to chunk 5 and stops
    (its end finishes its evaluations, not saved); the resumed training from chunk 4
    ends as the uninterrupted one (bitwise on a CPU), and writes the records of chunks
    1-10."""
    cfg = dataclasses.replace(ON, checkpoint_every=4)
    out = tmp_path / "part"
    first = _train(cfg, out, max_chunks=5)
    assert [r["chunk"] for r in first.records][::SEEDS] == [1, 2, 3, 4, 5]
    ckpt = loop.CheckpointManager(str(out / "checkpoints"))
    state, meta = ckpt.restore(first.state)
    assert meta["chunk"] == 4 and [i["chunk"] for i in meta["lane_evals"]] == [0, 1, 2, 3]
    assert int(np.sum(np.asarray(state.eval_lanes.left)[0] > 0)) == 4
    rest = _train(cfg, out, resume=True)
    assert [r["chunk"] for r in rest.records][::SEEDS] == list(range(1, 11))
    assert [{k: r[k] for k in EVAL_KEYS} for r in rest.records] == [
        {k: r[k] for k in EVAL_KEYS} for r in on_run.records]
    for f in ("agent", "buffer", "best_actor", "best_score", "best_env_steps"):
        for a, b in zip(_leaves(getattr(on_run.state, f)), _leaves(getattr(rest.state, f)),
                        strict=True):
            np.testing.assert_array_equal(a, b)
    resumed = [r for r in rest.records if r["chunk"] <= 4]
    assert {r["started"] for r in resumed} == {first.records[0]["started"]}
    lines = open(out / "metrics.jsonl").read().splitlines()
    assert len(lines) == (5 + 10) * SEEDS  # chunks 1-5, then 1-10 again on resuming


def test_an_interrupt_writes_the_waiting_records_before_its_checkpoint(tmp_path,
                                                                        monkeypatch):
    """Ctrl-C after chunk 3: the three chunks' evaluations are finished and written; the
    checkpoint then holds none in flight."""
    runs = loop.make_runs(ON, SEEDS)
    prog = loop.build_program(ON, runs)
    calls = []

    def chunk(ts):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return prog.chunk(ts)

    monkeypatch.setattr(loop, "build_program",
                        lambda cfg, r, *device_args: prog._replace(chunk=chunk))
    monkeypatch.setattr(loop.Progress, "write", lambda self, s: None)
    res = loop.train_loop(ON, runs, str(tmp_path / "run"), progress=False,
                          log=lambda s: None)
    assert res.interrupted
    assert [r["chunk"] for r in res.records][::SEEDS] == [1, 2, 3]
    assert all("eval_rmse_position" in r for r in res.records)
    assert not np.any(np.asarray(res.state.eval_lanes.left))
    _, meta = loop.CheckpointManager(str(tmp_path / "run" / "checkpoints")).restore(res.state)
    assert meta["interrupted"] and "lane_evals" not in meta
