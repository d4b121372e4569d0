"""Evaluations of the host loop: one run's records of an evaluation, the batched
evaluations of ``TrainConfig.eval_batch`` (:class:`PendingEvals`) and the records that
wait for the evaluation lanes of ``TrainConfig.eval_in_chunk`` (:class:`LaneEvals`)."""

from __future__ import annotations

import jax
import numpy as np

from hybrid_lmc_jax.agents.ensemble import stack_members
from hybrid_lmc_jax.fileio import to_jsonable
from hybrid_lmc_jax.training.compile_ahead import Ahead
from hybrid_lmc_jax.training.program import Program
from hybrid_lmc_jax.training.selection import eval_summary, selection_score


def eval_records(prog: Program, ts, evaluate=None) -> list[dict]:
    """Per run, the evaluation summary of ``ts`` (``evaluate``: a compiled
    ``prog.evaluate``, e.g. an :class:`Ahead`)."""
    return run_summaries(prog, jax.device_get((evaluate or prog.evaluate)(ts)))


def run_summaries(prog: Program, acc) -> list[dict]:
    """Per run, the summary of an evaluation's accumulators (leaves batched over runs)."""
    return [eval_summary(jax.tree_util.tree_map(lambda x, r=r: x[r], acc), prog.trainer.env)
            for r in range(len(prog.runs))]


def selection_scores(evals: list[dict]) -> np.ndarray:
    """Per run, the selection score of its evaluation (lower is better)."""
    return np.asarray([selection_score(e["eval_rmse_position"], e["eval_fell"])
                       for e in evals], np.float32)


class PendingEvals:
    """Chunks whose records wait for a batched evaluation (``TrainConfig.eval_batch``):
    the actor of each evaluated chunk is copied when the chunk ends, and
    :meth:`drain` evaluates the kept actors in one ``evaluate_many`` call (padded to
    ``size`` with the last, so one compilation serves every batch), keeps the best of
    them in order, and returns each chunk with its evaluations."""

    def __init__(self, prog: Program, size: int, run: Ahead | None = None):
        """``run``: the batched evaluation compiled ahead (made on first use if None)."""
        self.prog, self.size, self.items, self.run = prog, size, [], run

    def add(self, c: int, m: dict, wall: float, actor=None) -> None:
        self.items.append((c, m, wall, actor))

    def full(self) -> bool:
        return sum(a is not None for *_, a in self.items) >= self.size

    def drain(self, ts):
        """(ts with the best kept actor, [(chunk, metrics, evals, wall) in order])."""
        actors = [a for *_, a in self.items if a is not None]
        evals = iter(self._evaluate(ts, actors) if actors else [])
        out = []
        for c, m, wall, actor in self.items:
            ev = next(evals) if actor is not None else []
            if ev:
                ts = self.prog.keep_snapshot(ts, actor, np.asarray(m["env_steps"]),
                                             selection_scores(ev))
            out.append((c, m, ev, wall))
        self.items = []
        return ts, out

    def _evaluate(self, ts, actors: list) -> list[list[dict]]:
        """Per kept actor, per run, the evaluation summary (one batched call)."""
        if self.run is None:
            self.run = Ahead.evaluation(self.prog, ts, self.size)
        padded = actors + [actors[-1]] * (self.size - len(actors))
        acc = jax.device_get(self.run(ts, stack_members(padded)))
        return [run_summaries(self.prog, jax.tree_util.tree_map(lambda x, k=k: x[k], acc))
                for k in range(len(actors))]


class LaneEvals:
    """The chunks of a training with the evaluation lanes (``TrainConfig.eval_in_chunk``)
    whose records wait for their evaluation, in order: :meth:`take` reads the evaluation
    that ended in a chunk (or a :meth:`finish` call), keeps the best actor and files the
    records under the chunk whose actor was evaluated; :meth:`ready` hands out the chunks
    whose records are whole, in order. :meth:`meta` / :meth:`from_meta`: the waiting
    chunks in a checkpoint's metadata, so a resumed training writes their records."""

    def __init__(self, prog: Program, items: list[dict] | None = None,
                 run: Ahead | None = None):
        """``run``: ``prog.finish`` compiled ahead (None: compiled when first called)."""
        self.prog, self.items, self.run = prog, list(items or []), run or prog.finish

    def add(self, c: int, m: dict, wall: float, started: str, due: bool) -> None:
        self.items.append({"chunk": c, "metrics": m, "wall": wall, "started": started,
                           "due": due, "evals": None})

    def take(self, ts, lane):
        """``ts`` with the best actor kept, when ``lane`` (a LaneResult batched over runs)
        holds an evaluation that ended."""
        got = jax.device_get(lane._replace(actor=None))
        if not bool(np.asarray(got.done).reshape(-1)[0]):  # the runs step in lockstep
            return ts
        evals = run_summaries(self.prog, got.acc)
        ts = self.prog.keep_snapshot(ts, lane.actor, np.asarray(got.env_steps),
                                     selection_scores(evals))
        c = int(np.asarray(got.chunk).reshape(-1)[0])
        for item in self.items:
            if item["chunk"] == c:
                item["evals"] = evals
        return ts

    def waiting(self) -> bool:
        return any(item["due"] and item["evals"] is None for item in self.items)

    def ready(self) -> list[tuple]:
        """[(chunk, metrics, evals, wall, started)] of the chunks, first ones first, that
        wait for nothing."""
        out = []
        while self.items and not (self.items[0]["due"] and self.items[0]["evals"] is None):
            item = self.items.pop(0)
            out.append((item["chunk"], item["metrics"], item["evals"] or [], item["wall"],
                        item["started"]))
        return out

    def finish(self, ts):
        """Step the evaluations in flight without training until none waits."""
        for _ in range(self.prog.trainer.sizes.lanes.chunks + 1):
            if not self.waiting():
                return ts
            ts, lane = self.run(ts)
            ts = self.take(ts, lane)
        raise RuntimeError("the evaluations in flight did not end")

    def meta(self) -> dict:
        return {"lane_evals": [to_jsonable(item) for item in self.items]}

    @classmethod
    def from_meta(cls, prog: Program, meta: dict, run: Ahead | None = None) -> LaneEvals:
        items = [{**item, "metrics": {k: np.asarray(v) for k, v in item["metrics"].items()}}
                 for item in meta.get("lane_evals", [])]
        return cls(prog, items, run)
