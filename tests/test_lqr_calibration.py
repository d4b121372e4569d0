"""experiments/lqr_calibration.py's bookkeeping (no rollout): which cells are fitted and
which held out, the score and Table IV's ordering, on made-up cells."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "experiments"))

import lqr_calibration as L  # noqa: E402

PAPER = L.paper_cells()


def _cells(factor=lambda t, c, m: 1.0) -> dict:
    """Cells equal to the paper's times ``factor``."""
    t2 = {(t, c): {m: PAPER["table2"][(t, c, m)] * factor(t, c, m) for m in L.METRICS}
          | {"fell": 0.0, "lasted": 1.0} for t in L.TASKS for c in L.CASES}
    t4 = {g: {m: PAPER["table4"][(g, m)] * factor("IV", g, m) for m in L.METRICS}
          | {"fell": 0.0, "lasted": 1.0} for g in L.TABLE4_GAINS}
    return {"table2": t2, "table4": t4}


def test_the_paper_cells_and_which_are_fitted():
    assert len(PAPER["table2"]) == 27 and len(PAPER["table4"]) == 9
    assert PAPER["table2"][("balance", "case1", "position")] == 0.128
    assert PAPER["table4"][((-150, -350, -50, -50), "position")] == 0.1
    sc = L.score(_cells(), PAPER)
    roles = [r["role"] for r in sc["rows"]]
    assert roles.count("fitted (torso_com_x)") == 3  # Task 1 case 1 only
    assert roles.count("fitted (reference amplitude)") == 6  # Tasks 2, 3 velocity
    assert sc["held_out"] == 27 and sc["within"] == 27 and sc["fraction"] == 1.0
    assert all(o["same"] for o in sc["ordering"].values())
    assert L.misses_text(sc) == "none"


def test_misses_count_only_held_out_cells_beyond_25_percent():
    def factor(t, c, m):
        if c == "case3" and m == "pitch":
            return 1.6  # 3 held-out misses
        if (t, c) == ("balance", "case1"):
            return 3.0  # fitted: not counted
        if m == "velocity" and t in ("velocity", "position"):
            return 2.0  # fitted: not counted
        return 1.2  # within
    sc = L.score(_cells(factor), PAPER)
    assert sc["within"] == 24 and sc["held_out"] == 27
    assert sc["fraction"] == pytest.approx(24 / 27)
    # the cells no design choice looked at: all but case 3's 7 held-out ones, none missed
    assert (sc["blind_held_out"], sc["blind_within"]) == (20, 20)
    text = L.misses_text(sc)
    assert text.count("1.60 x") == 3 and "case1" not in text


def test_ordering_follows_the_position_values():
    gains = list(L.TABLE4_GAINS)

    def factor(t, c, m):  # make the stiffest gain the worst on position
        return 5.0 if (t == "IV" and c == gains[0] and m == "position") else 1.0
    order = L.ordering(_cells(factor), PAPER)
    assert not order["position"]["same"] and order["velocity"]["same"]
    assert order["position"]["ours"][-1] == [int(k) for k in gains[0]]


def test_log_loss_is_zero_at_the_paper_and_symmetric_in_ratio():
    assert L.log_loss([0.1, 0.2], [0.1, 0.2]) == 0.0
    assert L.log_loss([0.2], [0.1]) == pytest.approx(L.log_loss([0.05], [0.1]))
    assert np.isfinite(L.log_loss([0.0], [0.1]))
