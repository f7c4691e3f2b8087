"""The integration methods of `etc_jax.simulation.methods` alone, on scalar ODEs with closed forms.

Orders are measured as error ratios when h halves (2^(p+1) for a local error of
order p + 1); the dense output is checked inside the step against the exact
solution; the controller against y' = -lambda y step by step. References: the
closed forms only.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.simulation import methods

DOPRI = methods.Dopri5()


def f_exp_sin(t, y):
    """y' = cos(t) y, y(t) = y(t0) exp(sin t - sin t0): nonlinear in t, so no
    order is gained by the linear structure of a constant-coefficient problem."""
    return jnp.cos(t) * y


def exact_exp_sin(t0, y0, t):
    return y0 * np.exp(np.sin(t) - np.sin(t0))


def local_errors(step, hs, t0=0.3, y0=1.2):
    """|y1 - y(t0 + h)| of one step from the exact start, for each h."""
    out = []
    for h in hs:
        y1 = step(f_exp_sin, jnp.asarray(t0), jnp.asarray(y0), jnp.asarray(h))
        out.append(abs(float(y1) - exact_exp_sin(t0, y0, t0 + h)))
    return np.array(out)


def slopes(errors):
    return np.log2(errors[:-1] / errors[1:])


HS = 0.2 / 2.0 ** np.arange(5)


def test_dopri5_solution_is_of_order_five():
    # Local error O(h^6): ratio 64 when h halves.
    e = local_errors(lambda *a: DOPRI.step(*a)[0], HS)
    s = slopes(e)
    assert np.all(np.abs(s - 6) < 0.35), (e, s)


def test_dopri5_embedded_solution_is_of_order_four():
    # The embedded fourth-order solution y1 - err: local error O(h^5), ratio 32.
    e = local_errors(lambda *a: (lambda y1, err, _: y1 - err)(*DOPRI.step(*a)), HS)
    s = slopes(e)
    assert np.all(np.abs(s - 5) < 0.35), (e, s)


def test_dopri5_error_estimate_tracks_the_fourth_order_error():
    # err = y5 - y4 is the embedded solution's error to leading order: its relative
    # miss is of order h (the fifth-order solution's own error), shrinking with h.
    t0, y0 = 0.3, 1.2
    misses = []
    for h in HS[1:]:
        y1, err, _ = DOPRI.step(f_exp_sin, jnp.asarray(t0), jnp.asarray(y0), jnp.asarray(h))
        true4 = float(y1 - err) - exact_exp_sin(t0, y0, t0 + h)
        misses.append(abs(float(err) + true4) / abs(true4))
    assert misses[0] < 0.2 and np.all(np.diff(misses) < 0) and misses[-1] < 0.02, misses


def test_dopri5_global_error_is_of_order_five():
    t0, y0, T = 0.0, 1.0, 2.0
    errors = []
    for n in (10, 20, 40, 80):
        h, t, y = T / n, jnp.asarray(t0), jnp.asarray(y0)
        for _ in range(n):
            y = DOPRI.step(f_exp_sin, t, y, jnp.asarray(h))[0]
            t = t + h
        errors.append(abs(float(y) - exact_exp_sin(t0, y0, T)))
    s = slopes(np.array(errors))
    assert np.all(np.abs(s - 5) < 0.3), (errors, s)


@pytest.mark.parametrize("theta", [0.25, 0.5, 0.8])
def test_dopri5_dense_output_is_of_order_four_inside_the_step(theta):
    # Inside the step the dense output's error is O(h^5) (order 4): ratio 32 (from
    # h = 0.1 on: at 0.2 the error's leading coefficient is not yet dominant).
    t0, y0 = 0.3, 1.2
    errors = []
    for h in HS[1:]:
        y1, _, data = DOPRI.step(f_exp_sin, jnp.asarray(t0), jnp.asarray(y0), jnp.asarray(h))
        y = DOPRI.dense(jnp.asarray(y0), jnp.asarray(h), data, theta)
        errors.append(abs(float(y) - exact_exp_sin(t0, y0, t0 + theta * h)))
    s = slopes(np.array(errors))
    assert np.all(np.abs(s - 5) < 0.5), (errors, s)


def test_dopri5_dense_output_meets_the_step_at_both_ends():
    t0, y0, h = 0.3, 1.2, 0.1
    y1, _, data = DOPRI.step(f_exp_sin, jnp.asarray(t0), jnp.asarray(y0), jnp.asarray(h))
    assert float(DOPRI.dense(jnp.asarray(y0), h, data, 0.0)) == pytest.approx(y0, abs=1e-15)
    assert float(DOPRI.dense(jnp.asarray(y0), h, data, 1.0)) == pytest.approx(float(y1), abs=1e-15)


def test_fsal_stage_is_f_at_the_end():
    t0, y0, h = 0.3, 1.2, 0.1
    y1, _, data = DOPRI.step(f_exp_sin, jnp.asarray(t0), jnp.asarray(y0), jnp.asarray(h))
    assert float(DOPRI.first_stage(data)) == pytest.approx(float(f_exp_sin(t0 + h, y1)), rel=1e-15)
    # Given k1, the step is the same.
    again = DOPRI.step(f_exp_sin, jnp.asarray(t0), jnp.asarray(y0), jnp.asarray(h), f_exp_sin(t0, y0))[0]
    assert float(again) == float(y1)


@pytest.mark.parametrize("method,order", [(methods.RK4(), 4), (methods.Euler(), 1)])
def test_fixed_step_methods_have_their_order(method, order):
    e = local_errors(lambda *a: method.step(*a)[0], HS)
    assert np.all(np.abs(slopes(e) - (order + 1)) < 0.35)
    assert method.step(f_exp_sin, 0.0, jnp.asarray(1.0), 0.1)[1] is None  # no error estimate


def test_methods_handle_pytree_states():
    # The simulator's state is a NamedTuple of arrays: a rotation (x' = -v, v' = x).
    def f(t, y):
        return {"x": -y["v"], "v": y["x"]}

    y0 = {"x": jnp.asarray([1.0, 0.0]), "v": jnp.asarray([0.0, 1.0])}
    y1, err, data = DOPRI.step(f, 0.0, y0, 0.1)
    np.testing.assert_allclose(y1["x"], [np.cos(0.1), -np.sin(0.1)], atol=1e-9)
    np.testing.assert_allclose(DOPRI.dense(y0, 0.1, data, 0.5)["v"], [np.sin(0.05), np.cos(0.05)], atol=1e-8)
    assert methods.rms_norm(err, y0, y1, 1e-6, 1e-8) < 1


# -- the controller -------------------------------------------------------------------


LAMBDA = 50.0


def decay(t, y):
    return -LAMBDA * y


def test_controller_accepts_only_steps_within_the_tolerance_and_shrinks_rejected_ones():
    # Step by step on y' = -50 y, y(0) = 1, from a first step that is far too long.
    controller = methods.Controller(rtol=1e-6, atol=1e-9)
    method = methods.Dopri5(controller)
    t, y, h = 0.0, jnp.asarray(1.0), jnp.asarray(0.5)
    accepted = rejected = 0
    while t < 1.0:
        rest = 1.0 - t
        length, last, y1, accept, h_new, failed, _ = methods.attempt(method, decay, t, y, decay(t, y), h, rest,
                                                                     False)
        local = abs(float(y1) - float(y) * np.exp(-LAMBDA * float(length)))
        if bool(accept):
            # The fifth-order solution's true local error is below the tolerance
            # the fourth-order estimate was held to.
            assert local <= controller.atol + controller.rtol * max(abs(float(y)), abs(float(y1)))
            t = 1.0 if bool(last) else t + float(length)
            y = y1
            accepted += 1
        else:
            assert float(h_new) < float(length)
            rejected += 1
        assert not bool(failed)
        h = h_new
        assert accepted + rejected < 500
    assert rejected >= 1  # the first step of 0.5 s
    assert abs(float(y) - np.exp(-LAMBDA)) < 1e-6 * 1e-3 + 1e-9 * 50


def test_solve_integrates_to_its_tolerance():
    for rtol in (1e-4, 1e-7, 1e-10):
        method = methods.Dopri5(methods.Controller(rtol=rtol, atol=rtol * 1e-3))
        out = methods.solve(method, f_exp_sin, 0.0, jnp.asarray(1.0), 3.0, jnp.asarray(3.0), 10000, True)
        error = abs(float(out.y) - exact_exp_sin(0.0, 1.0, 3.0))
        assert error < 10 * rtol, (rtol, error)
        assert not bool(out.unresolved)
        assert 1 < int(out.attempts) < 10000


def test_solve_forces_its_last_attempt_and_flags_it():
    # Two attempts allowed for a span that needs many: the second goes to the end
    # without error control and is flagged.
    method = methods.Dopri5(methods.Controller(rtol=1e-10, atol=1e-12))
    out = methods.solve(method, decay, 0.0, jnp.asarray(1.0), 1.0, jnp.asarray(1.0), 2, True)
    assert int(out.attempts) == 2 and bool(out.unresolved)
    # Inactive: nothing is integrated.
    idle = methods.solve(method, decay, 0.0, jnp.asarray(1.0), 1.0, jnp.asarray(0.1), 2, False)
    assert float(idle.y) == 1.0 and int(idle.attempts) == 0 and not bool(idle.unresolved)


def test_controller_treats_a_non_finite_estimate_as_a_rejection():
    controller = methods.Controller()
    for norm in (np.nan, np.inf):
        accept, h = controller.propose(jnp.asarray(norm), jnp.asarray(1e-3), 5)
        assert not bool(accept) and float(h) == pytest.approx(1e-3 * controller.min_factor)
    accept, h = controller.propose(jnp.asarray(0.0), jnp.asarray(1e-3), 5)
    assert bool(accept) and float(h) == pytest.approx(1e-3 * controller.max_factor)


def test_methods_are_hashable_values():
    # Static arguments of a compiled program: equal methods hash alike.
    a = methods.get("dopri5", rtol=1e-7, atol=1e-9, max_substeps=10)
    b = methods.Dopri5(methods.Controller(rtol=1e-7, atol=1e-9), max_substeps=10)
    assert a == b and hash(a) == hash(b)
    assert methods.get("rk4") == methods.RK4() and methods.get(a) is a


# -- simulate's arguments ---------------------------------------------------------------


@pytest.mark.parametrize("kwargs,message", [
    (dict(method="dopri"), r"method='dopri' is not an option; choose one of \('rk4', 'euler', 'dopri5'\)"),
    (dict(method="dopri5", rtol=0.0), "rtol must be positive and finite, got 0.0"),
    (dict(method="dopri5", rtol=-1e-6), "rtol must be positive and finite, got -1e-06"),
    (dict(method="dopri5", atol=float("nan")), "atol must be positive and finite, got nan"),
    (dict(method="dopri5", atol=float("inf")), "atol must be positive and finite, got inf"),
    (dict(method="dopri5", rtol="1e-6"), "rtol must be a number, got '1e-6'"),
    (dict(method="dopri5", rtol=1e-17), "rtol = 1e-17 is below 4 machine epsilons of float64"),
    (dict(method="dopri5", max_substeps=0), "max_substeps must be a positive int, got 0"),
    (dict(method="dopri5", max_substeps=2.5), "max_substeps must be a positive int, got 2.5"),
    (dict(method="rk4", rtol=1e-6), r"rtol is for method='dopri5' \(error control\); method='rk4' has a fixed"),
    (dict(method="euler", atol=1e-6, max_substeps=3), "atol, max_substeps are for method='dopri5'"),
])
def test_bad_method_arguments_are_one_line_errors(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        ej.simulate(ej.paper_scenario("G1", 0), ej.AdaptiveETM(), T=0.01, dt=1e-3, **kwargs)
    assert "\n" not in str(err.value)
