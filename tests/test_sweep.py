"""Sweeps (issue: sweeps): a 2 x 2 x 1 x 1 grid gives the numbers of four separate
evaluations and compiles once (another grid of that size: no compilation at all); the
CSV and the heatmap PNG are written; heatmaps average over the other axes by hand.

Two compilations of the velocity LQR (1 s episodes): batch 4 points x 2 trials, batch 2.
"""

import csv
import json

import numpy as np
import pytest

from hybrid_lmc_jax.cli import main
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.evaluation import evaluate as E
from hybrid_lmc_jax.evaluation import sweep as S
from hybrid_lmc_jax.robot import params as P

EP = 1.0
MASS, GEAR = (4.05, 8.05), (1.0, 1.3)
TCX = [P.PLANT_TORSO_COM_X["satyrr"]]


@pytest.fixture(scope="module")
def swept():
    cfg, apply, params = E.lqr_setup(EnvConfig(task="velocity", episode_time=EP))
    points = S.grid(MASS, GEAR, [1.0], [0.0], TCX)
    before = E.TRACES[0]
    res = S.run_sweep(cfg, apply, params, points, trials=2)
    compiles = E.TRACES[0] - before
    return cfg, apply, params, points, res, compiles


def test_sweep_equals_four_separate_evaluations_and_compiles_once(swept):
    cfg, apply, params, points, res, compiles = swept
    assert compiles == 1
    assert [p.case_tuple() for p in points] == [(4.05, 1.0, 1.0, 0.0), (4.05, 1.3, 1.0, 0.0),
                                               (8.05, 1.0, 1.0, 0.0), (8.05, 1.3, 1.0, 0.0)]
    before = E.TRACES[0]
    other = S.run_sweep(cfg, apply, params, S.grid([5.0, 12.0], [0.9, 1.2], [1.2], [0.05], [0.02]),
                        trials=2)
    assert E.TRACES[0] == before  # the grid's values are data: no compilation
    singles = [E.evaluate_policy(cfg, apply, params, [p], trials=2) for p in points]
    assert E.TRACES[0] == before + 1  # the four separate evaluations share one program
    for k, one in enumerate(singles):  # batch sizes differ: float32 rounding (1e-6 seen)
        np.testing.assert_allclose(res.metrics.rmse[k], one.metrics.rmse[0], rtol=1e-5)
        np.testing.assert_array_equal(res.metrics.fell[k], one.metrics.fell[0])
        np.testing.assert_allclose(res.metrics.lasted[k], one.metrics.lasted[0])
    rm = res.metrics.rmse[:, :, 0]
    assert len({round(float(v), 6) for v in rm.mean(1)}) == 4  # the points differ
    assert not np.allclose(other.metrics.rmse, res.metrics.rmse, rtol=1e-3)


def test_cli_sweep_writes_csv_and_heatmaps(swept, tmp_path, capsys):
    _, _, _, points, res, _ = swept
    out, png = tmp_path / "sweep.csv", tmp_path / "heat.png"
    before = E.TRACES[0]
    args = ["sweep", "--method", "lqr", "--task", "velocity", "--mass", "4.05,8.05", "--gear",
            "1,1.3", "--trials", "2", "--episode-time", str(EP)]
    assert main(args + ["--out", str(out), "--plot", str(png)]) == 0
    assert E.TRACES[0] == before  # the same program as the sweep above
    assert "wrote" in capsys.readouterr().out
    with open(out, newline="") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["policy", "method", "mass", "gear", "friction", "com",
                              "torso_com_x", "trials", "rmse_position", "rmse_velocity",
                              "rmse_pitch", "fell", "lasted"]
    assert len(table) == 4
    for k, (row, p) in enumerate(zip(table, points, strict=True)):
        assert (row["policy"], row["method"], row["trials"]) == ("lqr", "lqr", "2")
        np.testing.assert_allclose([float(row[a]) for a in S.AXES], p.as_tuple(), rtol=1e-6)
        want = res.summary(k)
        assert float(row["rmse_position"]) == pytest.approx(want["rmse"]["position"], rel=1e-5)
        assert float(row["rmse_pitch"]) == pytest.approx(want["rmse"]["pitch"], rel=1e-5)
        assert int(row["fell"]) == want["fell"] and float(row["lasted"]) == want["lasted"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert main(args + ["--json", "--axes", "gear,mass"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["points"] == 4 and doc["axes"] == ["gear", "mass"] and len(doc["rows"]) == 4
    assert doc["rows"][3]["rmse_position"] == pytest.approx(float(table[3]["rmse_position"]),
                                                            rel=1e-5)


def test_heatmap_means_over_the_other_axes_and_axes_choice():
    rows = [{"policy": "p", "mass": m, "gear": g, "friction": f, "com": 0.0, "torso_com_x": 0.01,
             "rmse_position": 10 * m + g + 100 * f, "fell": int(f > 1), "trials": 2}
            for m in (1.0, 2.0) for g in (0.5, 1.5, 2.5) for f in (1.0, 2.0)]
    xs, ys, grid = S.heatmap(rows, "mass", "gear", "rmse_position")
    assert xs == [1.0, 2.0] and ys == [0.5, 1.5, 2.5]
    # mean over friction 1 and 2: 10 m + g + 150
    np.testing.assert_allclose(grid, [[10 * m + g + 150 for m in xs] for g in ys])
    one = {"torso_com_x": [0.01]}
    assert S.choose_axes({"mass": [1, 2], "gear": [1], "friction": [1, 2], "com": [0], **one}) \
        == ("mass", "friction")
    assert S.choose_axes({"mass": [1], "gear": [1], "friction": [1], "com": [0, 1], **one}) == \
        ("com", "mass")
    assert S.choose_axes({"mass": [1], "gear": [1], "friction": [1], "com": [0],
                          "torso_com_x": [0.0, 0.02]}) == ("torso_com_x", "mass")
    assert S.choose_axes({}, ["com", "gear"]) == ("com", "gear")
    for bad in (["mass"], ["mass", "mass"], ["mass", "speed"]):
        with pytest.raises(ValueError, match="--axes"):
            S.choose_axes({}, bad)
    assert "rmse_yaw" in S.columns(True) and "rmse_yaw" not in S.columns(False)
    with pytest.raises(ValueError, match="out of range"):
        S.grid([4.0, 100.0], [1.0], [1.0], [0.0], [0.0])
    with pytest.raises(ValueError, match="--torso-com-x needs at least one value"):
        S.grid([4.0], [1.0], [1.0], [0.0], [])
