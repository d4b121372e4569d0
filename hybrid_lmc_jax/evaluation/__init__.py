"""Evaluation: batched rollouts, the paper's RMSE metrics, parameter sweeps, the MuJoCo
(C engine) sim-to-sim check, and plots.

The public names below are imported lazily (on first use): the trainer imports
``evaluation.rollout`` and ``evaluation.metrics`` while ``training`` is still being
imported, so eager re-exports here would import every evaluation module (and what they
import) in the middle of that.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "RunningErrors": "metrics", "TrialMetrics": "metrics", "accumulate": "metrics",
    "errors_of": "metrics", "finalize": "metrics", "init_errors": "metrics",
    "summarize": "metrics",
    "lqr_policy": "rollout", "make_rollout": "rollout",
    "EvalResult": "evaluate", "evaluate_policy": "evaluate", "evaluate_tasks": "evaluate",
    "exported_setup": "evaluate", "lqr_setup": "evaluate", "trial_keys": "evaluate",
    "evaluate_mujoco": "mujoco_engine",
    "grid": "sweep", "run_sweep": "sweep", "write_csv": "sweep", "plot_sweep": "sweep",
    "plot_tracking": "plots", "plot_heatmaps": "plots",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(f"{__name__}.{_EXPORTS[name]}")
    return getattr(module, name)


def __dir__():
    return sorted(list(globals()) + __all__)
