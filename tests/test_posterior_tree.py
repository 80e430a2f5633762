"""The normal's angle in the summary: its interval is taken on the circle."""

import math

import numpy as np
import pytest

from cspace_bayes.posterior_tree import angle_stats


def _posterior(angles):
    import arviz as az

    e, f = np.cos(angles), np.sin(angles)
    shape = angles.shape
    zeros = np.zeros(shape)
    return az.from_dict(
        {"posterior": {"b": zeros, "c": zeros, "d": zeros, "e": e, "f": f}},
        dims={p: ["constraint"] for p in "bcdef"},
        coords={"constraint": ["near-pi", "near-0"]},
    )


def test_an_angle_near_pi_gets_a_narrow_interval_that_holds_it():
    rng = np.random.default_rng(3)
    centres = np.array([math.pi - 0.01, 0.3])
    angles = centres + 0.02 * rng.standard_normal((2, 2000, 2))  # many draws cross ±π
    assert (np.abs(np.arctan2(np.sin(angles[..., 0]), np.cos(angles[..., 0]))) > 3.0).all()
    params = np.zeros((2, 5))
    params[:, 3], params[:, 4] = np.cos(centres), np.sin(centres)
    stats = angle_stats(_posterior(angles), params, ["near-pi", "near-0"])
    np.testing.assert_allclose(stats["mean"], centres, atol=1e-12)
    np.testing.assert_allclose(stats["sd"], 0.02, rtol=0.05)
    width = 2 * 1.6448536269514722 * 0.02
    np.testing.assert_allclose(stats.q95 - stats.q05, width, rtol=0.08)
    assert (stats.q05 < stats["mean"]).all() and (stats["mean"] < stats.q95).all()
    assert stats.q95[0] > math.pi  # on the circle, not wrapped back to -π
    assert stats.r_hat.between(0.99, 1.01).all() and (stats.ess_bulk > 1000).all()


def test_one_chain_has_no_r_hat_and_no_posterior_only_the_mean():
    angles = 0.5 + 0.01 * np.random.default_rng(4).standard_normal((1, 500, 2))
    params = np.tile([0.0, 0.0, 0.0, math.cos(0.5), math.sin(0.5)], (2, 1))
    stats = angle_stats(_posterior(angles), params, ["near-pi", "near-0"])
    assert stats.r_hat.isna().all() and stats.ess_bulk.isna().all()
    assert stats["sd"].notna().all()
    bare = angle_stats(None, params, ["near-pi", "near-0"])
    assert bare["mean"].to_numpy() == pytest.approx([0.5, 0.5])
    assert bare.drop(columns="mean").isna().all().all()
