"""The profile of the log posterior, and the Laplace intervals that it widens."""

import math
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cspace_bayes.profile import MIN_WIDENING, PROFILE_LEVEL, laplace_widening, profile_drop

# A posterior whose profile along x0 is g(x0) = 2 log(1 + x0²/4) (x1 follows x0² at the
# profile): curvature 1 at the mode, so a Laplace sd of 1 and a 90 % bound of 1.645,
# where g is only 1.03; g reaches the level 1.3528 at x0 = 2 √(e^0.6764 − 1) = 1.9664.
HEAVY_BOUND = 2 * math.sqrt(math.exp(PROFILE_LEVEL / 2) - 1)


def heavy(x):
    return 2 * jnp.log1p(x[0] ** 2 / 4) + 0.5 * (x[1] - x[0] ** 2) ** 2 / 0.1


def gaussian(x):
    return 0.5 * (x[0] ** 2 / 0.3**2 + (x[1] - 0.5 * x[0]) ** 2 / 0.2**2)


def derivatives(objective):
    grad, hess = jax.grad(objective), jax.hessian(objective)
    return jax.jit(objective), jax.jit(lambda x: (grad(x), hess(x)))


def laplace(objective, mode):
    return np.linalg.inv(np.asarray(jax.hessian(objective)(jnp.asarray(mode))))


def test_the_profile_drop_maximises_over_the_other_coordinates():
    value, grad_hess = derivatives(heavy)
    drop, point = profile_drop(value, grad_hess, np.zeros(2), 0, 1.5)
    assert drop == pytest.approx(2 * math.log1p(1.5**2 / 4), abs=1e-9)
    np.testing.assert_allclose(point, [1.5, 1.5**2], atol=1e-6)


def undefined_beyond(x):
    # finite for x1 <= 2 only (the first-order density where two surfaces of a state
    # become one); the other coordinate's minimum, x1 = 3, lies beyond
    return 0.5 * x[0] ** 2 + 0.5 * (x[1] - 3) ** 2 + 0.0 * jnp.sqrt(2 - x[1])


def test_the_profile_search_refuses_points_where_the_posterior_is_not_finite():
    # SciPy's trust-exact builds its model at each proposed point: a NaN Hessian there
    # raised "array must not contain infs or NaNs" (catalogue scenes 2 and 38, --profile)
    value, grad_hess = derivatives(undefined_beyond)
    drop, point = profile_drop(value, grad_hess, np.zeros(2), 0, 0.5)
    assert 1.99 < point[1] <= 2.0 and point[0] == 0.5
    assert drop == pytest.approx(0.5 * 0.5**2 + 0.5 * (point[1] - 3) ** 2 - 4.5, abs=1e-12)


def test_a_profile_that_starts_where_the_posterior_is_not_finite_is_infinite():
    # the interval that follows can only be too narrow, never wider than the data allow
    value, grad_hess = derivatives(undefined_beyond)
    drop, point = profile_drop(value, grad_hess, np.zeros(2), 0, 0.5, warm=np.array([0.0, 2.5]))
    assert drop == math.inf
    np.testing.assert_array_equal(point, [0.5, 2.5])


def test_a_gaussian_posterior_keeps_its_laplace_intervals():
    value, grad_hess = derivatives(gaussian)
    cov = laplace(gaussian, np.zeros(2))
    widening = laplace_widening(value, grad_hess, np.zeros(2), cov, [0, 1], np.full(2, 10.0))
    assert widening.widened.size == 0
    np.testing.assert_array_equal(widening.low, 1.0)
    assert np.isnan(widening.upper).all()


def test_a_profile_wider_than_the_laplace_interval_widens_it_to_its_level():
    value, grad_hess = derivatives(heavy)
    cov = laplace(heavy, np.zeros(2))
    assert cov[0, 0] == pytest.approx(1.0)
    widening = laplace_widening(value, grad_hess, np.zeros(2), cov, [0], np.full(2, 10.0))
    # three halvings of the bracket (1.645, 3.29): the bound to within 0.21
    assert widening.upper[0] == pytest.approx(HEAVY_BOUND, abs=0.21)
    assert widening.lower[0] == pytest.approx(-HEAVY_BOUND, abs=0.21)
    assert widening.high[0] == pytest.approx(widening.upper[0] / NormalDist().inv_cdf(0.95))
    assert widening.factor(0) >= MIN_WIDENING
    assert list(widening.widened) == [0]


def test_a_coordinate_open_to_its_limit_is_widened_to_the_limit():
    # Flat beyond |x0| > 1 but for a slope too weak to reach the level before the limit 3.
    def flat(x):
        return 0.5 * jnp.tanh(x[0]) ** 2 + 0.5 * x[1] ** 2

    value, grad_hess = derivatives(flat)
    cov = laplace(flat, np.zeros(2))
    widening = laplace_widening(value, grad_hess, np.zeros(2), cov, [0], np.array([3.0, 3.0]))
    assert widening.upper[0] == 3.0 and widening.lower[0] == -3.0
    # and a limit inside the Laplace interval leaves the coordinate alone
    widening = laplace_widening(value, grad_hess, np.zeros(2), cov, [0], np.array([1.0, 1.0]))
    assert widening.widened.size == 0


def test_the_profile_check_is_maps_alone():
    import cspace_bayes as cb
    from cspace_bayes.simulate import example_problem

    for method in ("tls", "nuts"):
        with pytest.raises(cb.InputError, match=f"not of {method}'s"):
            cb.fit(example_problem(), method, profile=True)


@pytest.mark.slow
def test_map_applies_a_widening_to_its_draws_sds_intervals_and_flags(monkeypatch):
    # The floor-wall scene with a made-up widening of b-10's offset, 3 × above the mode:
    # map's draws stretch there, and b-10's sds and b, c, d intervals are the draws'.
    import cspace_bayes as cb
    import cspace_bayes.fitting as fitting
    from cspace_bayes.problem import make_layout
    from cspace_bayes.profile import Widening
    from cspace_bayes.simulate import example_problem

    problem = example_problem()
    layout = make_layout(problem)
    k = problem.constraints.index("b-10")
    j = 2 * len(layout.vertices) + 2 * int(layout.edge_of[k])  # its edge's offset
    text = "the log posterior's profile is wider ...: b 3× the Laplace width"

    def made_up(problem, layout, mode, cov, sd, length_scale):
        low, high = np.ones(len(mode.flat)), np.ones(len(mode.flat))
        high[j] = 3.0
        nan = np.full(len(mode.flat), np.nan)
        return Widening(low, high, nan, nan), {"b-10": text}

    plain = cb.fit(problem, "map")
    monkeypatch.setattr(fitting, "_profile_check", made_up)
    result = cb.fit(problem, "map", profile=True)
    assert result.widened == {"b-10": text}
    assert result.posterior["posterior"].attrs["profile_widened"] == f"b-10: {text}"
    flags = result.flags.set_index("constraint")
    assert text in flags.loc["b-10", "reasons"] and text not in flags.loc["b-8", "reasons"]
    draws = result.posterior["posterior"]["b"].sel(constraint="b-10").to_numpy().ravel()
    base = plain.posterior["posterior"]["b"].sel(constraint="b-10").to_numpy().ravel()
    mode = result.params[k, 0]  # the same draws (the same seed), stretched above the mode
    np.testing.assert_allclose(
        np.sort(draws[draws > mode] - mode), np.sort(3 * (base[base > mode] - mode))
    )
    summary = result.summary().set_index(["constraint", "parameter"])
    assert summary.loc[("b-10", "b"), "q95"] == pytest.approx(np.quantile(draws, 0.95))
    assert result.sd[k, 0] == pytest.approx(draws.std(ddof=1))
    # never narrower than the Laplace approximation's, for any parameter
    assert np.all(result.sd[k] >= plain.sd[k])
    bcd = summary.loc["b-10"].loc[list("bcd")]
    plain_bcd = plain.summary().set_index(["constraint", "parameter"]).loc["b-10"].loc[list("bcd")]
    assert np.all(bcd.q05 <= plain_bcd.q05) and np.all(bcd.q95 >= plain_bcd.q95)
    other = problem.constraints.index("b-8")
    np.testing.assert_array_equal(result.sd[other], plain.sd[other])


@pytest.mark.slow
def test_the_profile_of_a_loose_normal_is_wider_than_its_laplace_interval(spindle_map):
    # The simulated spindle, seed 0: g-5's normal, which only state 29's 240 samples
    # see, lies in a curved valley (the loose block of nuts); its profile is wider than
    # the Laplace interval (measured 1.7 ×). The determined constraints are not profiled.
    from cspace_bayes.fitting import _profile_check
    from cspace_bayes.posterior import laplace_cov
    from cspace_bayes.problem import make_layout

    _, plain = spindle_map
    assert plain.widened == {} and "profile_widened" not in plain.posterior["posterior"].attrs
    layout = make_layout(plain.problem)
    cov, sd = laplace_cov(layout, plain.mode)
    widening, widened = _profile_check(plain.problem, layout, plain.mode, cov, sd, 1.0)
    assert "g-5" in widened
    assert "the intervals are the profile's: normal " in widened["g-5"]
    k = plain.constraints.index("g-5")
    j = 2 * len(layout.vertices) + 2 * int(layout.edge_of[k]) + 1  # its normal's angle
    assert widening.factor(j) > 1.3
    for name in ("b-10", "e-1"):  # determined
        assert name not in widened
