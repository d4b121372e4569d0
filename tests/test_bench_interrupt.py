"""Bench section 3 stopped by a SIGINT (keeps its curve, the bench still exits 130) and
the default section list that experiments/gpu_session.sh reads; faked programs, nothing
compiles. Apart from tests/test_bench.py to keep both modules short."""

import json
import math

import pytest

from hybrid_lmc_jax import bench
from hybrid_lmc_jax.cli import main


def _by_id(targets):
    return {t["id"]: t for t in targets}


# ------------------------------------------------- an interrupt during section 3's training
def _fake_training(monkeypatch, interrupt_at=3, steps_per_chunk=100):
    """Section 3's programs replaced by Python stand-ins (nothing compiles): the state is
    the number of chunks run, each chunk ``steps_per_chunk`` env steps; chunk call
    ``interrupt_at`` raises KeyboardInterrupt, as a SIGINT landing in it would. The
    evaluation's rmse_x falls 1, 1/2, 1/3, ... and the LQR's is 0.2 (target 0.12, never
    reached). Returns the list of the chunk's calls."""
    from types import SimpleNamespace

    import numpy as np

    from hybrid_lmc_jax.bench import time_to_target as T

    calls = []

    def chunk(ts):
        calls.append(ts)
        if len(calls) == interrupt_at:
            raise KeyboardInterrupt
        return ts + 1, {"params_finite": np.ones(1),
                        "env_steps": np.array([steps_per_chunk * (ts + 1)])}

    prog = SimpleNamespace(trainer=SimpleNamespace(env=None), evaluate=None)
    monkeypatch.setattr(T.loop, "build_program", lambda cfg, runs, devices: prog)
    monkeypatch.setattr(T.loop, "memory_plan", lambda p: "planned: fake")
    monkeypatch.setattr(T.loop, "compile_programs", lambda p, names, concurrent: {
        "init": (lambda: 0, 0.1), "chunk": (chunk, 0.2)})
    monkeypatch.setattr(T, "compile_ahead", lambda f, ts: (
        lambda ts: {"chunks": np.array([ts])}, 0.0))
    monkeypatch.setattr(T, "eval_summary", lambda acc, env: {
        "eval_rmse_position": 1.0 / (1 + int(acc["chunks"])), "eval_return": 0.0,
        "eval_fell": 0.0})
    monkeypatch.setattr(T, "lqr_evaluation", lambda cfg, devices=1: {
        "eval_rmse_position": 0.2, "seconds": 0.0})
    return calls


def test_train_curve_keeps_its_curve_on_an_interrupt_when_asked(monkeypatch):
    calls = _fake_training(monkeypatch)
    cfg = bench.train_config(bench.make_plan(bench.options(quick=True)), "hybrid_lmc")
    from hybrid_lmc_jax.training import loop

    runs = loop.make_runs(cfg)
    res = bench.train_curve(cfg, runs, 10**9, 1e6, bench.Budget(1e6), keep_state=True,
                            keep_on_interrupt=True)
    assert len(calls) == 3 and res["stopped"] == "interrupted" and res["reached"] is None
    assert [p["env_steps"] for p in res["curve"]] == [0, 100, 200]
    assert [p["chunk"] for p in res["curve"]] == [0, 1, 2]
    assert not hasattr(res, "state")  # the interrupted chunk may have consumed it
    calls.clear()  # section 4 and fast_preset_sweep: the interrupt propagates as before
    with pytest.raises(KeyboardInterrupt):
        bench.train_curve(cfg, runs, 10**9, 1e6, bench.Budget(1e6))
    assert len(calls) == 3


def test_interrupted_section_3_keeps_its_curve_and_the_bench_stops_with_130(
        monkeypatch, tmp_path):
    """A SIGINT in section 3's third chunk: bench.json/.md keep its two trained points and
    the untrained one, row 25.5 says how far it got, section 4 never runs, exit 130."""
    from hybrid_lmc_jax.bench import run as R

    _fake_training(monkeypatch)
    peer_calls = []
    monkeypatch.setitem(R._RUNNERS, "peer", lambda plan, budget: peer_calls.append(1))
    out = tmp_path / "b"
    assert main(["bench", "--quick", "--sections", "3,4", "--steps", "1000000",
                 "--out-dir", str(out)]) == 130
    assert peer_calls == []
    doc = json.loads((out / "bench.json").read_text())
    assert "peer" not in doc["sections"]
    s = doc["sections"]["time_to_target"]
    assert s["status"] == "interrupted" and "KeyboardInterrupt" in s["error"]
    assert [p["env_steps"] for p in s["rows"]] == [0, 100, 200]
    su = s["summary"]
    assert su["stopped"] == "interrupted" and su["reached"] is False
    assert su["env_steps_run"] == 200 and math.isclose(su["best_rmse_position"], 1 / 3)
    row = _by_id(doc["targets"])["25.5"]
    assert row["pass"] is None  # stopped after a moment: it decides nothing about 60 s
    assert row["note"].startswith("not reached (interrupted after 200 env steps and ")
    assert "best rmse_x 0.3333 vs target 0.12)" in row["note"]
    md = (out / "bench.md").read_text()
    assert "status **interrupted**" in md and row["note"] in md
    assert "| stopped by | interrupted |" in md and "| 200 |" in md  # the curve's last point


def test_time_to_target_row_of_an_interrupted_run():
    """Past the goal's 60 s without reaching the target: a MISS with the partial figures
    (the H100 run of `gpu_session.sh bench --sections 3,2`, cut by its deadline)."""
    su = {"seconds_to_target": None, "stopped": "interrupted", "env_steps_run": 3_170_000,
          "seconds_run": 95.0, "best_rmse_position": 0.097, "target_rmse_position": 0.076}
    row = _by_id(bench.evaluate_targets({"time_to_target": {"summary": su}}))["25.5"]
    assert row["pass"] is False and row["figure"] == "not reached (interrupted)"
    assert row["note"] == ("not reached (interrupted after 3,170,000 env steps and 95 s, "
                           "best rmse_x 0.097 vs target 0.076)")


def test_cli_default_sections_are_the_package_constant():
    """experiments/gpu_session.sh reads bench.DEFAULT_SECTIONS for a bench stage without
    --sections: it must be what ``hlmc bench`` runs by default."""
    from hybrid_lmc_jax.cli import BenchArgs

    assert bench.parse_sections(BenchArgs().sections) == bench.DEFAULT_SECTIONS
    assert bench.options().sections == bench.DEFAULT_SECTIONS


def test_gpu_session_compile_timed_names_real_experiments():
    """gpu_session.sh runs the experiments of its COMPILE_TIMED list without the
    persistent compilation cache (their compile times are compiles): each name must be an
    experiments/NAME.py, and every script that writes a compile time must be listed."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[1] / "experiments"
    text = (root / "gpu_session.sh").read_text()
    listed = re.search(r'^COMPILE_TIMED="([^"]*)"', text, re.M).group(1).replace("\\\n", " ")
    names = set(listed.split())
    assert names and all((root / f"{n}.py").is_file() for n in names), names
    timed = {p.stem for p in root.glob("*.py")
             if re.search(r"compile_s\b|compile \(s\)", p.read_text())}
    assert timed <= names, timed - names
