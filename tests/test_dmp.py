"""Tests of the DMP (tasks/dmp.py, docs/tasks.md#sec-2.4).

References: the basis values listed in docs/tasks.md#sec-2.4, scipy.integrate.solve_ivp on the same
ODE, the analytic limit of the recursion, and the direct recursion for the response matrices.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp

from npss.tasks.dmp import (
    basis_centres,
    basis_widths,
    forcing_features,
    integrate,
    phases,
    response_matrices,
)

ALPHA_Z, TAU, DT, STEPS = 25.0, 2.0, 0.01, 200
DS = DT / TAU


def hole_features(steps: int = STEPS, dt: float = DT) -> np.ndarray:
    centres = basis_centres(5, 2.5)
    return forcing_features(phases(dt * np.arange(steps), TAU, 2.5), centres,
                            basis_widths(centres, 3.0))


def test_basis_centres_and_widths_match_the_documented_values():
    centres = basis_centres(5, 2.5)
    np.testing.assert_allclose(centres, [1, 0.535261, 0.286505, 0.153355, 0.082085], atol=1e-6)
    np.testing.assert_allclose(basis_widths(centres, 3.0),
                               [13.8901, 48.481, 169.2155, 590.62, 590.62], rtol=1e-5)


def test_phase_decays_from_one_to_exp_minus_alpha():
    np.testing.assert_allclose(phases(np.array([0.0, TAU]), TAU, 2.5), [1.0, np.exp(-2.5)])


@given(st.floats(0.0, 1.0))
def test_normalised_basis_features_sum_to_the_phase(x):
    centres = basis_centres(5, 2.5)
    features = forcing_features(np.array([x]), centres, basis_widths(centres, 3.0))
    assert np.all(features >= 0)
    np.testing.assert_allclose(features.sum(), x, rtol=1e-12, atol=1e-300)


def test_zero_weights_converge_to_the_goal():
    """Critically damped: the residual at t = 2 s is a fixed fraction of |g - y0|, within 1e-4 rad
    for |g - y0| <= 0.85 rad (docs/tasks.md#sec-2.9). The Euler discretisation gives 1.11e-4 |g -
    y0|, more than the continuous ODE's 13.5 exp(-12.5) = 5e-5; the golden row 'zeros' confirms it
    (tip
    y = 0.000875 = 5 sin(1.75e-4) for g - y0 = -pi/2)."""
    goals = np.linspace(-0.85, 0.85, 9)
    ys, zs = integrate(np.zeros((9, 5)), goals, np.zeros(9), np.zeros(9), hole_features(),
                       ALPHA_Z, DS)
    assert np.all(np.abs(ys[:, -1] - goals) < 1e-4)
    assert np.all(np.abs(zs[:, -1]) < 1e-2)
    ys, _ = integrate(np.zeros(5), 0.0, np.pi / 2, 0.0, hole_features(), ALPHA_Z, DS)
    np.testing.assert_allclose(ys[-1], np.pi / 2 * 1.114e-4, rtol=1e-3)


def reference_ode(goal: float, y0: float, s_eval: np.ndarray):
    """solve_ivp of y' = z, z' = alpha_z (beta_z (g - y) - z) in phase time s = t / tau."""
    def rhs(_s, state):
        return [state[1], ALPHA_Z * (ALPHA_Z / 4 * (goal - state[0]) - state[1])]

    return solve_ivp(rhs, (0.0, s_eval[-1]), [y0, 0.0], t_eval=s_eval, rtol=1e-11, atol=1e-12).y


@pytest.mark.parametrize(("goal", "y0"), [(1.3, -0.4), (0.0, np.pi / 2), (-2.0, 1.0)])
def test_integration_matches_solve_ivp_with_first_order_convergence(goal, y0):
    exact = reference_ode(goal, y0, DS * np.arange(1, STEPS + 1))
    errors = []
    for refine in (1, 2, 4):
        ys, zs = integrate(np.zeros(5), goal, y0, 0.0, hole_features(STEPS * refine, DT / refine),
                           ALPHA_Z, DS / refine)
        errors.append(np.abs(ys[refine - 1 :: refine] - exact[0]).max())
        if refine == 1:
            assert np.abs(zs - exact[1]).max() < 0.05 * np.abs(exact[1]).max()
    assert errors[0] < 0.03 * abs(goal - y0)
    # symplectic Euler is first order: halving the step halves the error
    assert 1.8 < errors[0] / errors[1] < 2.2 and 1.8 < errors[1] / errors[2] < 2.2


@settings(max_examples=30, deadline=None)
@given(arrays(np.float64, (3, 8), elements=st.floats(-100, 100)))
def test_response_matrices_equal_the_direct_recursion(inputs):
    """inputs rows = [W_1..5, g, y0, z0]; the response maps reproduce z of integrate()."""
    features = hole_features()
    response, start = response_matrices(features, ALPHA_Z, DS)
    assert response.shape == (STEPS, 6) and start.shape == (STEPS, 2)
    _, zs = integrate(inputs[:, :5], inputs[:, 5], inputs[:, 6], inputs[:, 7], features,
                      ALPHA_Z, DS)
    linear = inputs[:, :6] @ response.T + inputs[:, 6:] @ start.T
    np.testing.assert_allclose(linear, zs, rtol=1e-9, atol=1e-9 * (1 + np.abs(inputs).max()))


def test_forcing_moves_the_trajectory_and_integration_does_not_mutate_inputs():
    weights = np.array([[50.0, -20.0, 0.0, 10.0, 5.0]])
    goals, y0, z0 = np.array([0.5]), np.array([0.0]), np.array([0.0])
    copies = [a.copy() for a in (weights, goals, y0, z0)]
    forced, _ = integrate(weights, goals, y0, z0, hole_features(), ALPHA_Z, DS)
    free, _ = integrate(np.zeros((1, 5)), goals, y0, z0, hole_features(), ALPHA_Z, DS)
    assert np.abs(forced - free).max() > 0.05
    for before, after in zip(copies, (weights, goals, y0, z0), strict=True):
        np.testing.assert_array_equal(before, after)
