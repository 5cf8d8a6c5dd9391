"""Statistics against hand-computed values."""

import math

import numpy as np
import pytest

from uam.metrics import cv_curve, mcnemar_test, summarize, wilson_interval, z_test_proportion


def test_paper_z_test():
    """Eq. 29: p = 0.30, p0 = 0.383, n = 100 -> Z ~ -1.7 (paper), p ~ 0.044."""
    z, p = z_test_proportion(0.30, 0.383, 100)
    assert z == pytest.approx((0.30 - 0.383) / math.sqrt(0.383 * 0.617 / 100))
    assert round(z, 1) == -1.7
    assert z == pytest.approx(-1.7074, abs=1e-4)
    # the paper's 0.0446 is Phi(-1.70), i.e. Z rounded first; unrounded Phi(-1.7074) = 0.0439
    assert p == pytest.approx(0.0439, abs=2e-4)
    assert z_test_proportion(0.30, 0.383, 100)[1] < 0.05
    with pytest.raises(ValueError, match="p0 must be in"):
        z_test_proportion(0.3, 1.0, 100)


def test_wilson_interval_hand_computed():
    lo, hi = wilson_interval(99, 100)
    assert lo == pytest.approx(0.94552, abs=1e-4) and hi == pytest.approx(0.99823, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.23659, abs=1e-4) and hi == pytest.approx(0.76341, abs=1e-4)


def test_mcnemar_exact():
    a = [True] * 5 + [True] * 10 + [False] * 3
    b = [False] * 5 + [True] * 10 + [False] * 3
    r = mcnemar_test(a, b)
    assert r["a_only"] == 5 and r["b_only"] == 0
    assert r["p_value"] == pytest.approx(2 / 32)
    assert mcnemar_test([True, False], [True, False])["p_value"] == 1.0
    big = mcnemar_test([True] * 1300 + [False] * 1200, [False] * 1300 + [True] * 1200)
    assert big["a_only"] == 1300 and 0.04 < big["p_value"] < 0.06  # normal approx: z = 2.0, p = 0.046
    with pytest.raises(ValueError, match="paired"):
        mcnemar_test([True], [True, False])


def test_cv_curve():
    ks, cv = cv_curve([1.0, 3.0] * 100, step=100)
    assert ks.tolist() == [100, 200]
    np.testing.assert_allclose(cv, [0.5, 0.5])


def test_summarize_pools_aircraft_of_successful_episodes():
    recs = [
        {
            "success": True,
            "crossing_times": [40.0, 50.0],
            "n_actions": 4,
            "n_invalid": 1,
            "length": 100,
            "return": 1.0,
            "commands_per_aircraft": 2.0,
            "mean_crossing_time": 45.0,
        },
        {
            "success": False,
            "crossing_times": [30.0, float("nan")],
            "n_actions": 6,
            "n_invalid": 0,
            "length": 50,
            "return": -1.0,
            "commands_per_aircraft": 3.0,
            "mean_crossing_time": 30.0,
        },
    ]
    s = summarize(recs)
    assert s["success_rate"] == 0.5 and s["mean_crossing_time"] == 45.0
    assert s["invalid_share"] == 0.1 and s["mean_length"] == 75.0 and s["commands_per_aircraft"] == 2.5
