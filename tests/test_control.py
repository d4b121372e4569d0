"""Foundation tests 1 and 2: eq. (1)'s linearization and the LQR gain."""

import numpy as np
import pytest
import scipy.linalg

from hybrid_lmc_jax.control import (
    PAPER_K,
    TABLE1,
    WIPParams,
    analytic_ab,
    care_gain,
    closed_loop_eigs,
    linearize,
    lqr_gain,
    report,
)


@pytest.mark.parametrize("torque_reaction", [False, True])
def test_autodiff_linearization_matches_analytic(torque_reaction):
    a, b = linearize(TABLE1, torque_reaction)
    a_ref, b_ref = analytic_ab(TABLE1, torque_reaction)
    np.testing.assert_allclose(a, a_ref, atol=1e-6, rtol=0)
    np.testing.assert_allclose(b, b_ref, atol=1e-6, rtol=0)
    # the pendulum is open-loop unstable: one positive real eigenvalue
    assert np.max(np.linalg.eigvals(a).real) > 1.0


def test_linearization_other_parameters():
    p = WIPParams(m0=10.8, L=0.35, I0=0.3)
    a, b = linearize(p)
    a_ref, b_ref = analytic_ab(p)
    np.testing.assert_allclose(a, a_ref, atol=1e-6)
    np.testing.assert_allclose(b, b_ref, atol=1e-6)


def test_paper_gain_stable_in_documented_convention():
    rep = report(PAPER_K)
    assert rep.stable
    assert rep.max_real == pytest.approx(-0.775, abs=0.01)  # docs/design.md: about -0.78
    # the printed sign of theta in eq. (1) (theta -> -theta) makes the same K unstable
    flipped = np.array(PAPER_K) * np.array([1, -1, 1, -1])
    assert np.max(closed_loop_eigs(flipped).real) > 0
    # the robot's true torque-driven dynamics (reaction torque on the body): still stable
    assert np.max(closed_loop_eigs(PAPER_K, torque_reaction=True).real) < 0


@pytest.mark.parametrize("q,r", [((1e4, 1e4, 1e3, 1e2), 1.0), ((10.0, 100.0, 1.0, 1.0), 0.5)])
def test_control_lqr_equals_scipy_care(q, r):
    k = lqr_gain(q, r)
    np.testing.assert_allclose(k, care_gain(q, r), rtol=1e-8, atol=1e-8)
    # and it is the Riccati solution by hand: K = R^-1 B^T P
    a, b = linearize()
    p = scipy.linalg.solve_continuous_are(a, b, np.diag(q), np.array([[r]]))
    np.testing.assert_allclose(k, (b.T @ p / r).ravel(), rtol=1e-8)
    assert np.max(closed_loop_eigs(k).real) < 0


def test_bad_weights_rejected():
    with pytest.raises(ValueError, match="R must be"):
        lqr_gain((1, 1, 1, 1), -1.0)
    with pytest.raises(ValueError, match="Q must"):
        lqr_gain((1, 1, 1), 1.0)
    with pytest.raises(ValueError, match="finite"):
        report((1, float("nan"), 1, 1))
