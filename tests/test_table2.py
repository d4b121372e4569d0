"""Table II's script (experiments/table2_benchmark.py): its --quick run writes the table,
saves every group and rebuilds the table from saved groups (issue: evaluation and
experiments, test 3). Its own module so that the suite's two workers share the two
longest tests (this one and bench's) instead of queueing them on one."""

import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))


@pytest.mark.slow
def test_table2_quick_writes_results(tmp_path, monkeypatch, capsys):
    import table2_benchmark

    # a clean tree's commit (saved evaluations are reused only at a known, clean commit)
    monkeypatch.setenv("HLMC_COMMIT", "0123abc")
    out = str(tmp_path)
    # one evaluation trial a cell (quick: 2): nothing below depends on the trials
    argv = ["--quick", "--steps", "800", "--trials", "1", "--out-dir", out]
    # the next group's programs compiled while one trains (off by default on a CPU)
    assert table2_benchmark.main(argv + ["--compile-next"]) == 0
    md = open(os.path.join(out, "table2_benchmark.md")).read()
    for task in ("Task 1: balance", "Task 2: velocity", "Task 3: position"):
        assert task in md
    assert "QUICK" in md and "[0.147]" in md  # the paper's LQR position RMSE, Task 2 case 1
    data = json.load(open(os.path.join(out, "table2_benchmark.json")))
    cell = data["table"]["velocity"]["case1"]["position"]
    assert set(cell) == {"lqr", "ddpg", "sac", "ddpg_lqr", "sac_lqr", "bcf", "hybrid_lmc"}
    assert all(v["mean"] > 0 for v in cell.values())
    assert data["groups_resumed"] == [] and data["evaluations_loaded"] == []  # all fresh
    assert data["compile_next"] is True
    for png in ("fig5_tracking.png", "fig6ab_learning_curves.png"):
        assert open(os.path.join(out, png), "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    # every group is saved; a later invocation assembles the same table from them
    store = os.path.join(out, "table2_groups")
    assert sorted(os.listdir(store)) == ["bcf.npz", "ddpg.npz", "hybrid_lmc.npz", "lqr.npz",
                                         "sac.npz"]
    os.remove(os.path.join(out, "table2_benchmark.json"))
    capsys.readouterr()
    # sac's finished training reused: its saved evaluation (same parameters) and the
    # LQR's are loaded, not evaluated again
    assert table2_benchmark.main(argv + ["--groups", "sac"]) == 0
    again = json.load(open(os.path.join(out, "table2_benchmark.json")))
    assert again["table"] == data["table"] and again["groups_here"] == ["sac"]
    assert again["groups_resumed"] == ["sac"] and again["evaluations_loaded"] == ["lqr", "sac"]
    md = open(os.path.join(out, "table2_benchmark.md")).read()
    assert "Trainings resumed from the checkpoints of an earlier invocation: sac" in md
    assert "Evaluations loaded from table2_groups/ (the same parameters" in md
    assert "evaluated from other parameters" not in capsys.readouterr().out
    # a saved evaluation of other parameters, or at another commit, is not taken
    key = table2_benchmark.evaluation_key([np.ones(3)])
    assert key is not None and table2_benchmark.evaluation_key([np.zeros(3)]) != key
    sz = table2_benchmark.C.size_of(table2_benchmark.C.parse_args("t", argv, trains=True))
    runs = table2_benchmark.group_runs("sac", table2_benchmark.GROUPS[0][1], sz)[1]
    assert table2_benchmark.load_group(store, "sac", sz, True, runs) is not None
    assert table2_benchmark.load_group(store, "sac", sz, True, runs, key) is None
    assert "evaluated from other parameters" in capsys.readouterr().out
    monkeypatch.setenv("HLMC_COMMIT", "4567def")
    assert table2_benchmark.evaluation_key([np.ones(3)]) != key
    # a missing group: the trained ones are saved, no table is written (bcf: the group
    # of fewest runs to evaluate again)
    os.remove(os.path.join(out, "table2_benchmark.json"))
    os.remove(os.path.join(store, "hybrid_lmc.npz"))
    assert table2_benchmark.main(argv + ["--groups", "bcf"]) == 0
    assert not os.path.exists(os.path.join(out, "table2_benchmark.json"))
    # another size does not mix with the saved groups
    assert table2_benchmark.load_group(store, "sac", table2_benchmark.C.size(True, 2, 800, 1),
                                       True, []) is None


def test_background_runs_calls_in_order_on_its_own_thread_and_reraises():
    """common.Background, which runs Table II's evaluations beside the next training:
    calls in submission order on one other (daemon) thread, results and errors through
    the Futures, and the thread ends when the block is left."""
    import threading

    import common as C

    seen = []

    def call(i):
        seen.append((i, threading.current_thread()))
        if i == 2:
            raise ValueError("call 2 failed")
        return i * 10

    with C.Background() as bg:
        futs = [bg.submit(call, i) for i in range(4)]
        assert [f.result(timeout=30) for f in (futs[0], futs[1], futs[3])] == [0, 10, 30]
        with pytest.raises(ValueError, match="call 2 failed"):
            futs[2].result(timeout=30)
    assert [i for i, _ in seen] == [0, 1, 2, 3]
    (worker,) = {t for _, t in seen}
    assert worker is not threading.current_thread() and worker.daemon
    worker.join(timeout=30)
    assert not worker.is_alive()


def test_table2_unreadable_group_file_is_ignored(capsys, tmp_path):
    import table2_benchmark as T2

    good = tmp_path / "good.npz"
    np.savez_compressed(good, meta=np.asarray("{}"), rmse=np.zeros(3))
    (tmp_path / "sac.npz").write_bytes(good.read_bytes()[:40])  # truncated zip
    assert T2.load_group(str(tmp_path), "sac", T2.C.size(True), True, []) is None
    assert "unreadable" in capsys.readouterr().out


def test_table2_bad_groups_exit_2(capsys, tmp_path):
    import table2_benchmark

    assert table2_benchmark.main(["--quick", "--groups", "sac,foo",
                                  "--out-dir", str(tmp_path)]) == 2
    assert "unknown group foo" in capsys.readouterr().err
    assert table2_benchmark.main(["--quick", "--groups", "sac", "--export-hybrid",
                                  str(tmp_path / "p.npz"), "--out-dir", str(tmp_path)]) == 2
    assert os.listdir(tmp_path) == []


def test_table2_columns_are_methods_of_the_table():
    """paper_values.METHOD_ORDER, Table II's seven columns (TABLE2's lists are by
    position), is the paper's order, kept by hand: every column is a method of the table
    (methods.py), in the table's order. Not equality: a learner added to the table brings
    methods that are no column of the paper's table."""
    from paper_values import METHOD_ORDER, TABLE2

    from hybrid_lmc_jax.methods import METHOD_NAMES

    assert len(set(METHOD_ORDER)) == len(METHOD_ORDER) == 7
    assert METHOD_ORDER == tuple(n for n in METHOD_NAMES if n in METHOD_ORDER)
    assert {len(v) for task in TABLE2.values() for case in task.values()
            for v in case.values()} == {len(METHOD_ORDER)}


def test_table2_best_method_ranks_fallen_methods_last():
    import table2_benchmark as T2
    from paper_values import METHOD_ORDER

    cell = {m: {"mean": 0.2 + 0.01 * i, "fell_trials": 0} for i, m in enumerate(METHOD_ORDER)}
    cell["ddpg"] = {"mean": 0.05, "fell_trials": 5}  # fell at once: a short, small RMSE
    assert T2.best_method(cell) == METHOD_ORDER[0]
    cell["hybrid_lmc"]["mean"] = 0.1
    assert T2.best_method(cell) == "hybrid_lmc"
    for m in METHOD_ORDER:
        cell[m]["fell_trials"] = 1
    assert T2.best_method(cell) == "ddpg"  # all fell: the lowest RMSE


def _curve_records(methods, tasks, seeds=(0, 1), steps=(100, 200)):
    return [{"method": m, "task": t, "seed": s, "env_steps": n, "eval_return": 10.0 + s + n / 100}
            for m in methods for t in tasks for s in seeds for n in steps]


def _dashed(ax):
    return [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]


def test_table2_curves_draw_the_lqr_on_the_curves_trials_dashed():
    """Issue 27, item 3: Fig. 6 (a, b) carries the LQR's return on the same evaluation
    trials (the mean over the curves' seeds) as one dashed line a panel, labelled."""
    import matplotlib.pyplot as plt
    import table2_benchmark as T2

    records = _curve_records(("sac", "hybrid_lmc"), ("velocity",)) + _curve_records(
        ("sac",), ("balance",), seeds=(0,))
    base = [{"task": t, "seed": s, "eval_return": v} for t, s, v in
            (("velocity", 0, 4.0), ("velocity", 1, 6.0), ("velocity", 7, 99.0),
             ("balance", 0, 3.0), ("balance", 1, 99.0))]
    fig = T2.curves_figure(records, baseline=base)
    try:
        for ax, want in zip(fig.axes, (5.0, 3.0), strict=True):  # seeds 0-1; seed 0 only
            (line,) = _dashed(ax)
            assert line.get_label() == "LQR (same trials)"
            assert line.get_ydata()[0] == pytest.approx(want)
            assert "LQR (same trials)" in [t.get_text() for t in ax.get_legend().get_texts()]
    finally:
        plt.close(fig)
    fig = T2.curves_figure(records)  # without a baseline: no dashed line
    try:
        assert not any(_dashed(ax) for ax in fig.axes)
    finally:
        plt.close(fig)


def test_table2_lqr_curve_baseline_names_each_runs_task_and_seed(monkeypatch):
    """The baseline is logs.lqr_baseline of runs naming the trainings' trials: one record
    per (task, seed), each tagged with its run's task and seed."""
    import common as C
    import table2_benchmark as T2

    from hybrid_lmc_jax.training import logs

    seen = {}

    def fake(cfg, runs):
        seen["runs"] = runs
        return [{"run": r.name, "eval_return": float(i)} for i, r in enumerate(runs)]

    monkeypatch.setattr(logs, "lqr_baseline", fake)
    base = T2.lqr_curve_baseline(C.size(True, 2, 800, 2))
    assert sorted((b["task"], b["seed"]) for b in base) == sorted(
        (r.task, r.seed) for r in seen["runs"])
    assert {b["task"] for b in base} == {"velocity", "balance"}
    assert len({b["seed"] for b in base}) == 2
