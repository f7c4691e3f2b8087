"""Theorem 1's matrix Pi and the search for Pi < 0, against hand computations."""

import numpy as np
import pytest

import etc_jax as ej
from etc_jax.theory import lmi
from lmi_reference import hand_pi

# A 2-agent H = L + diag(k) with L = [[1, -1], [-1, 1]], k = (2, 1).
H2 = np.array([[3.0, -1.0], [-1.0, 2.0]])
H2_SQUARED = np.array([[10.0, -5.0], [-5.0, 5.0]])  # by hand
C_HAT = (0.1, 0.2)  # diagonal; C_hat H is then not symmetric
DELTA_D = (0.5, 0.25)  # diagonal; Delta_D H^2 is then not symmetric


def test_pi_is_symmetric_of_size_4n():
    for H in (H2, ej.G1 + np.diag(ej.PAPER_PINNING["G1"])):
        pi = lmi.pi_matrix(H, c_hat=np.linspace(0.01, 0.1, len(H)), delta_d=np.linspace(0.2, 1, len(H)))
        assert pi.shape == (4 * len(H),) * 2
        np.testing.assert_array_equal(pi, pi.T)


def test_pi_equals_the_hand_computation_on_two_agents():
    pi = lmi.pi_matrix(H2, c_hat=C_HAT, delta_d=DELTA_D)
    np.testing.assert_allclose(pi, hand_pi(H2, H2_SQUARED, C_HAT, DELTA_D), rtol=1e-13, atol=1e-12)


def test_pi_blocks_carry_the_printed_scalars():
    b = lmi.pi_blocks(H2)
    # kappa = max{-2 (1.5 + 10.25 + 1/60), 10.25, 1/60} = eta / 2.
    assert b["kappa"] == pytest.approx(10.25)
    np.testing.assert_allclose(b["A12"], 1.375 * np.eye(2))
    np.testing.assert_allclose(b["A22"], -1.5 * np.eye(2))
    np.testing.assert_allclose(b["A23"], (-20.5 + 0.75 + 35 * 20.5 / 60 + 0.5 / 60) * np.eye(2))
    np.testing.assert_allclose(b["A33"], (20.5 / 30 - 35 * 20.5 + 10.25) * np.eye(2))
    # The paper's C_hat = H^{-1} / 20 makes C_hat H = I / 20 and A11 = 8.075 I - 20 H^2.
    np.testing.assert_allclose(b["A11"], 8.075 * np.eye(2) - 20 * H2_SQUARED, atol=1e-12)


def test_seed_point_fails_through_the_11_block():
    # A principal block bounds lambda_max from below: lambda_max(Pi) >= 8.075 - 20 lambda_min(H)^2.
    for name in ("G1", "G2"):
        L, k = ej.paper_graph(name)
        H = L + np.diag(k)
        bound = 8.075 - 20 * np.linalg.eigvalsh(H)[0] ** 2
        assert bound > 0
        assert lmi.lambda_max(H) >= bound - 1e-9


def test_pendulum_constants_and_their_infeasibility():
    consts = lmi.pendulum_constants(ej.Pendulum())
    assert consts == pytest.approx({"varsigma": -0.1, "rho": 9.8 / 4})
    # With rho = g/l > 1 the (2,2) entry (rho - 1) varpi + (varsigma + rho/2) eta + ... is positive.
    b = lmi.pi_blocks(H2, **consts, varpi=3.0, eta=0.1)
    assert b["A22"][0, 0] > 0 and lmi.lambda_max(H2, **consts, varpi=3.0, eta=0.1) >= b["A22"][0, 0]


@pytest.mark.parametrize(
    "H, message",
    [
        (np.ones((2, 3)), "square"),
        (np.array([[2.0, -1.0], [0.0, 2.0]]), "symmetric"),
        (np.array([[1.0, -1.0], [-1.0, 1.0]]), "positive definite"),
        (np.array([[1.0, np.nan], [np.nan, 1.0]]), "non-finite"),
    ],
)
def test_bad_h_is_rejected_by_name(H, message):
    with pytest.raises(ValueError, match=message):
        lmi.pi_matrix(H)


def test_bad_parameters_are_rejected_by_name():
    with pytest.raises(ValueError, match="omega must be a positive"):
        lmi.pi_matrix(H2, omega=-1.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        lmi.pi_matrix(H2, lamda=1.0)
    with pytest.raises(ValueError, match="c_hat must be"):
        lmi.pi_matrix(H2, c_hat=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="cannot search over rho"):
        lmi.search(H2, free=("rho",))


def test_minimiser_finds_the_known_minimum_of_a_toy_family():
    # M(t) = [[(t - 2)^2 - 1, 0.1], [0.1, -3]]: lambda_max is smallest, about -1, at t = 2.
    import jax.numpy as jnp

    def matrix(theta):
        a = (theta["t"] - 2.0) ** 2 - 1.0
        return jnp.array([[a, 0.1], [0.1, -3.0]])

    theta, value = lmi.minimise_max_eigenvalue(matrix, {"t": jnp.array([-3.0, 6.0])}, steps=800,
                                               learning_rate=0.05)
    np.testing.assert_allclose(np.asarray(theta["t"]), 2.0, atol=0.05)
    exact = np.linalg.eigvalsh(np.array([[-1.0, 0.1], [0.1, -3.0]]))[-1]
    np.testing.assert_allclose(np.asarray(value), exact, atol=0.01)


def test_search_finds_a_feasible_point_of_a_problem_built_to_have_one():
    # H with lambda_min ~ 0.22: the paper's point is infeasible there (A11 has 8.075 - 20 * 0.05 > 0),
    # but a hand-picked point is feasible, checked on the entry-by-entry matrix.
    H = np.array([[1.5, -1.0], [-1.0, 1.0]])
    H_sq = np.array([[3.25, -2.5], [-2.5, 2.0]])  # by hand
    seed_like = hand_pi(H, H_sq, (1 / 20 / 1.5, 1 / 20), (0.5, 0.5))
    assert np.linalg.eigvalsh(seed_like)[-1] > 0
    known = hand_pi(H, H_sq, (0.01, 0.01), (0.5, 0.5), mu=0.01, eta=1.75, omega=700.0)
    assert np.linalg.eigvalsh(known)[-1] < 0

    result = lmi.search(H, starts=3, steps=150, seed=1)
    assert result.success and result.lambda_max < 0
    p = result.params
    found = hand_pi(H, H_sq, p["c_hat"], p["delta_d"], mu=p["mu"], varpi=p["varpi"], eta=p["eta"],
                    omega=p["omega"])
    assert np.linalg.eigvalsh(found)[-1] == pytest.approx(result.lambda_max, abs=1e-8)
    assert np.linalg.eigvalsh(found)[-1] < 0


def test_search_reports_failure_when_no_point_exists():
    # Under the pendulum's own constants the (2,2) entry is positive for every parameter.
    result = lmi.search(H2, fixed=lmi.pendulum_constants(ej.Pendulum()), starts=3, steps=150)
    assert not result.success and result.lambda_max > 0
