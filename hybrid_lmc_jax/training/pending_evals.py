"""Evaluations of the host loop: one run's records of an evaluation, and the batched
evaluations of ``TrainConfig.eval_batch`` (:class:`PendingEvals`)."""

from __future__ import annotations

import jax
import numpy as np

from hybrid_lmc_jax.agents.ensemble import stack_members
from hybrid_lmc_jax.training.compile_ahead import Ahead
from hybrid_lmc_jax.training.program import Program
from hybrid_lmc_jax.training.trainer import eval_summary, selection_score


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
