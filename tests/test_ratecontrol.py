"""encoder.pwt.ratecontrol: the root finder and the quality summary."""

import math

import pytest

from encoder.pwt.ratecontrol import quality, solve_step


def counted(f):
    calls = []

    def g(x):
        calls.append(x)
        return f(x)
    return g, calls


@pytest.mark.parametrize("increasing", [True, False])
def test_solve_step_lands_in_the_acceptance_window(increasing):
    # bytes-like (decreasing) and distortion-like (increasing) power laws
    f = (lambda x: 3.0 * x ** 1.7) if increasing else (lambda x: 5e4 * x ** -0.8)
    goal, rtol = 1000.0, 0.004
    g, calls = counted(f)
    d = solve_step(g, goal, 1e-6, 1e6, increasing=increasing, rtol=rtol)
    assert goal * (1 - rtol) < f(d) <= goal
    assert len(calls) <= 10                      # regula falsi on logs: a few evaluations


def test_solve_step_with_a_good_guess_costs_one_evaluation():
    f = lambda x: x * x                           # noqa: E731
    d0 = solve_step(f, 4.0, 0.01, 100.0, increasing=True)
    g, calls = counted(f)
    assert solve_step(g, 4.0, 0.01, 100.0, increasing=True, guess=d0) == d0
    assert len(calls) == 1
    # a guess off by a factor walks toward the root and still lands in the window
    g, calls = counted(f)
    d = solve_step(g, 4.0, 0.01, 100.0, increasing=True, guess=d0 * 3.0)
    assert 4.0 * (1 - 0.004) < d * d <= 4.0


def test_solve_step_returns_the_feasible_end_when_the_goal_is_out_of_range():
    f = lambda x: x                               # noqa: E731
    assert solve_step(f, 1e9, 1.0, 10.0, increasing=True) == pytest.approx(10.0)  # all fit
    assert solve_step(f, 1e-9, 1.0, 10.0, increasing=True) == pytest.approx(1.0)  # none fits
    g = lambda x: 1.0 / x                         # noqa: E731
    assert solve_step(g, 1e-9, 1.0, 10.0, increasing=False) == pytest.approx(10.0)


def test_quality_of_a_distortion():
    q = quality(4.0, 100, 2.0, 50.0)
    assert q["mse"] == 0.04 and q["rmse"] == pytest.approx(0.2)
    assert q["psnr"] == pytest.approx(10 * math.log10(4.0 / 0.04))
    assert q["energy"] == pytest.approx(1 - 4.0 / 50.0)
    assert quality(0.0, 10, 1.0, 0.0)["psnr"] == float("inf")
