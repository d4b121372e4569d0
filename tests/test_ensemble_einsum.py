"""experiments/ensemble_einsum.py at a tiny size: the einsum critic step computes the vmapped
Critic's losses (and the check notices when it does not), the HLO matmul counter (on the
compiled program and on GPU-style text), and a run of main that writes both files."""

import json
import os
import sys

import jax
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import ensemble_einsum as E  # noqa: E402

TINY = dict(members=3, hidden=(8, 8), batch=4, steps=2)


def _losses(form, params=None):
    critic, p0, data = E.init_problem(TINY["members"], TINY["hidden"], n_data=64)
    step, state = E.make_form(form, critic, p0 if params is None else params(p0))
    run = E.program(step, TINY["members"], TINY["batch"], TINY["steps"])
    _, losses = run(state, data, jax.random.PRNGKey(1))
    assert losses.shape == (TINY["steps"], TINY["members"])
    return losses


def test_einsum_form_computes_the_vmapped_critics_losses():
    v, e = _losses("vmap"), _losses("einsum")
    check = E.compare_losses(v, e)
    assert check["ok"] and check["max_rel_diff"] < 1e-5, check
    # a different member's parameters in the einsum form: the check must see it
    def nudge(p):
        return jax.tree.map(lambda x: x.at[1].multiply(1.5), p)
    bad = E.compare_losses(v, _losses("einsum", nudge))
    assert not bad["ok"] and bad["max_rel_diff"] > 1e-2, bad


def test_to_einsum_keeps_member_and_critic_axes():
    _, params, _ = E.init_problem(2, (8, 8), n_data=8)
    layers = E.to_einsum(params)
    assert [lay["kernel"].shape for lay in layers] == [(2, 2, 16, 8), (2, 2, 8, 8), (2, 2, 8, 1)]
    assert [lay["bias"].shape for lay in layers] == [(2, 2, 8), (2, 2, 8), (2, 2, 1)]


GPU_STYLE = """HloModule m
%gemm_fusion_dot.1_computation (p0: f32[10,256,256], p1: f32[10,256,256]) -> f32[10,256,256] {
  %parameter_0 = f32[10,256,256]{2,1,0} parameter(0)
  %parameter_1 = f32[10,256,256]{2,1,0} parameter(1)
  ROOT %dot.7 = f32[10,256,256]{2,1,0} dot(%parameter_0, %parameter_1), lhs_batch_dims={0}, lhs_contracting_dims={2}, rhs_batch_dims={0}, rhs_contracting_dims={1}
}
ENTRY %main (a: f32[10,256,256], x: f32[2560,16], w: f32[16,512]) -> f32[10,256,256] {
  %a = f32[10,256,256]{2,1,0} parameter(0)
  %x = f32[2560,16]{1,0} parameter(1)
  %w = f32[16,512]{1,0} parameter(2)
  %gemm_fusion_dot.1 = f32[10,256,256]{2,1,0} fusion(%a, %a), kind=kCustom, calls=%gemm_fusion_dot.1_computation, backend_config={"fusion_backend_config":{"kind":"__triton_gemm"}}
  %custom-call.3 = (f32[2560,512]{1,0}, s8[4194304]{0}) custom-call(%x, %w), custom_call_target="__cublas$gemm", backend_config={"gemm_backend_config":{"dot_dimension_numbers":{"lhs_contracting_dimensions":["1"],"rhs_contracting_dimensions":["0"],"lhs_batch_dimensions":[],"rhs_batch_dimensions":[]}}}
  %fusion.2 = f32[10,256,256]{2,1,0} fusion(%gemm_fusion_dot.1), kind=kLoop, calls=%fused_relu
  ROOT %t = f32[10,256,256]{2,1,0} copy(%fusion.2)
}"""


def test_matmul_counts_read_gpu_style_text():
    c = E.matmul_counts(GPU_STYLE)
    assert {k: c[k] for k in ("dots", "gemm_calls", "gemm_fusions", "convolutions",
                              "matmuls")} == {"dots": 1, "gemm_calls": 1, "gemm_fusions": 1,
                                              "convolutions": 0, "matmuls": 2}
    assert c["sizes"] == {"b 10, m 256, n 256, k 256": 1,
                          "__cublas$gemm b 1, m 512, n 2560, k 16": 1}
    assert "f32[10,256,256] = f32[10,256,256] x f32[10,256,256]" in c["shapes"]


def test_main_writes_both_files(tmp_path, capsys):
    assert E.main(["--quick", "--hidden", "8,8", "--batch", "4", "--members", "1,3",
                   "--steps", "2", "--reps", "2", "--out-dir", str(tmp_path)]) == 0
    doc = json.load(open(tmp_path / "ensemble_einsum.json"))
    assert [(r["form"], r["members"]) for r in doc["rows"]] == [
        ("vmap", 1), ("einsum", 1), ("vmap", 3), ("einsum", 3)]
    for r in doc["rows"]:
        assert r["matmul"]["matmuls"] > 0 and r["matmul"]["dots"] > 0, r["matmul"]
        assert r["ms_per_step"] > 0 and r["hlo"]["whiles"] >= 1
    assert all(c["ok"] for c in doc["checks"].values())
    assert doc["rows"][0]["ratio"] == pytest.approx(1.0)
    md = (tmp_path / "ensemble_einsum.md").read_text()
    for text in ("- device: ", "- commit: ", "- date: ", "--members 1,3", "## What it means",
                 "M = 3 / M = 1: vmap"):
        assert text in md, text
    assert "M=3" in capsys.readouterr().out


def test_bad_members_exit_2():
    with pytest.raises(SystemExit) as e:
        E.main(["--members", "0,x"])
    assert e.value.code == 2
