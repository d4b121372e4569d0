"""experiments/gemm_roofline.py: the matmul shapes and their FLOP / byte counts, the chain
it times, and a --quick run's files."""

import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import gemm_roofline as G  # noqa: E402


def test_flops_and_bytes_of_the_critics_hidden_layer():
    # M = 1: twin critics, [2, 256, 256] x [2, 256, 256]
    flops, nbytes = G.flops_bytes("hidden", 1, 256, 256, 4)
    assert flops == 2 * 2 * 256 ** 3
    assert nbytes == 3 * 4 * 2 * 256 * 256
    # bfloat16 operands halve the operands' bytes, not the float32 result's
    assert G.flops_bytes("hidden", 10, 256, 256, 2)[1] == (2 * 2 + 4) * 20 * 256 * 256
    # the unbatched matmul does the batched one's FLOPs on one shared weight
    assert G.flops_bytes("flat", 10, 256, 256, 4)[0] == G.flops_bytes("hidden", 10, 256,
                                                                     256, 4)[0]


def test_the_chain_is_that_many_dependent_matmuls():
    x = np.random.default_rng(0).normal(size=(2, 4, 4)).astype(np.float32)
    w = np.random.default_rng(1).normal(size=(2, 4, 4)).astype(np.float32)
    got = np.asarray(G.chain_fn("nbk,nkh->nbh", "highest", 3)(x, w))
    want = x
    for _ in range(3):
        want = np.einsum("nbk,nkh->nbh", want, w)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_quick_run_writes_json_and_md(tmp_path):
    assert G.main(["--quick", "--members", "1,2", "--precisions", "default,bf16",
                   "--out-dir", str(tmp_path)]) == 0
    doc = json.load(open(tmp_path / "gemm_roofline_quick.json"))
    rows = doc["rows"]
    assert len(rows) == 2 * len(G.SHAPES) * 2
    assert all(r["us"] > 0 and r["gbps"] > 0 for r in rows)
    assert doc["bandwidth"]["gbps"] > 0
    md = (tmp_path / "gemm_roofline_quick.md").read_text()
    assert "| hidden | 2 | [4, 16, 16] x [4, 16, 16] | bf16 |" in md


def test_bad_members_exit_2(capsys):
    for bad in ("0", "1,0"):
        with pytest.raises(SystemExit) as e:
            G.main(["--members", bad])
        assert e.value.code == 2
        assert "argument --members: must be" in capsys.readouterr().err


def test_unknown_precision_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        G.main(["--precisions", "fp8"])
    assert e.value.code == 2
    assert "--precisions: fp8 unknown" in capsys.readouterr().err
