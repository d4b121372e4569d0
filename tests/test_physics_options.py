"""experiments/physics_options.py: SimOptions' solver and disable flags reach the model,
and a --quick run's table (the default's row is its own baseline)."""

import json
import os
import sys

import mujoco
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "experiments"))

import physics_options as PO  # noqa: E402

from hybrid_lmc_jax.robot import Satyrr, SimOptions  # noqa: E402


def test_solver_and_disable_flags_reach_the_compiled_model():
    m = Satyrr(SimOptions(solver="CG", disable=("warmstart", "eulerdamp"))).mj_model
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_CG
    assert m.opt.disableflags == (mujoco.mjtDisableBit.mjDSBL_WARMSTART
                                  | mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    d = Satyrr(SimOptions()).mj_model.opt  # the defaults: Newton, nothing disabled
    assert (d.solver, d.disableflags) == (mujoco.mjtSolver.mjSOL_NEWTON, 0)
    with pytest.raises(ValueError, match="disable"):
        SimOptions(disable=("eulerdamping",))
    with pytest.raises(ValueError, match="solver"):
        SimOptions(solver="PGS")  # MJX has none


def test_every_candidate_is_a_valid_sim_option():
    assert list(PO.CANDIDATES)[0] == "default" and PO.sim_of("default") == SimOptions()
    for name in PO.CANDIDATES:
        assert isinstance(PO.sim_of(name), SimOptions)


def test_pretrained_policy_runs_on_the_candidates_physics():
    cfg, apply, params = PO.pretrained_setup(PO.sim_of("iterations_2"))
    assert (cfg.sim.iterations, cfg.sim.ls_iterations) == (2, 2)
    assert cfg.sim == SimOptions(iterations=2, ls_iterations=2) and callable(apply)
    with pytest.raises(SystemExit, match="pretrained policy is on the satyrr plant, not wip"):
        PO.pretrained_setup(SimOptions(plant="wip"))


@pytest.mark.slow
def test_quick_run_writes_a_row_per_candidate(tmp_path):
    names = ["default", "iterations_1"]
    assert PO.main(["--quick", "--candidates", ",".join(names[::-1]),
                    "--out-dir", str(tmp_path)]) == 0
    doc = json.load(open(tmp_path / "physics_options_quick.json"))
    rows = {r["name"]: r for r in doc["rows"]}
    assert [r["name"] for r in doc["rows"]] == names  # the baseline first, as asked
    base = rows["default"]
    assert len(base["diff"]) == 27 and all(v == 0.0 for v in base["diff"].values())
    assert base["keeps"] and base["engine"]["vs_c_same"] < 1e-8  # float64: MJX == C
    one = rows["iterations_1"]
    assert one["cost"][0]["whiles"] < base["cost"][0]["whiles"]  # no solver while-loop
    assert one["engine"]["vs_c_default"] > 1e-8  # one Newton step is another trajectory
    md = (tmp_path / "physics_options_quick.md").read_text()
    assert all(f"| {n} |" in md for n in names) and "QUICK" in md


def test_cost_only_features_the_model_lacks_compile_to_the_same_program(tmp_path):
    assert PO.main(["--quick", "--cost-only", "--candidates", "default,unused_off",
                    "--out-dir", str(tmp_path)]) == 0
    doc = json.load(open(tmp_path / "physics_options_quick_cost.json"))
    base, off = (r["cost"][0] for r in doc["rows"])
    assert "diff" not in doc["rows"][0]  # no fidelity measured
    # MJX skips equality, frictionloss, limits, ... statically when the model has none
    for k in ("fusions", "whiles", "custom_calls", "instructions", "trips"):
        assert off[k] == base[k], k
    assert base["ms_min"] <= base["ms_per_step"]
