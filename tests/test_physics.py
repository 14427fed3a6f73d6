import math

import numpy as np
import pytest

from embolus.physics import bifurcation_weights, choose, cylinder_length, is_held, lifetime, radius_at_age
from embolus.units import MM, m_to_si


@pytest.mark.parametrize("a0_mm, minutes", [(0.15, 27.6), (0.30, 110.0)])
def test_lifetimes_of_the_paper(a0_mm, minutes):
    t_min = lifetime(a0_mm * MM, m_to_si(97.5)) / 60
    assert t_min == pytest.approx(4 * math.pi * 97.5 * a0_mm**2)
    assert abs(t_min - minutes) < 0.3


def test_more_soluble_gas_dissolves_faster():
    assert lifetime(0.1 * MM, m_to_si(97.5 / 20)) == pytest.approx(lifetime(0.1 * MM, m_to_si(97.5)) / 20)


def test_radius_shrinks_as_square_root():
    life = 100.0
    assert radius_at_age(2.0, 0.0, life) == 2.0
    assert radius_at_age(2.0, 75.0, life) == pytest.approx(1.0)
    assert radius_at_age(2.0, 100.0, life) == 0.0
    ages = np.linspace(0, 99, 50)
    sizes = [radius_at_age(1.0, t, life) for t in ages]
    assert np.all(np.diff(sizes) < 0)


def test_cylinder_length():
    r = 1e-5
    assert cylinder_length(r, r) == 0.0
    a = 2 * r
    assert cylinder_length(a, r) == pytest.approx((4 / 3) * (a**3 - r**3) / r**2)


def test_hold_test_either_side_of_its_boundary():
    r, a, K = 10e-6, 15e-6, 10.0
    critical = 2 * K * cylinder_length(a, r) / r  # pi r^2 dp = 2 K pi r Lc
    assert is_held(a, r, critical * (1 - 1e-9), K, True)
    assert not is_held(a, r, critical * (1 + 1e-9), K, True)
    # rigid spheres ignore the pressure; nothing that fits is ever held
    assert is_held(a, r, 1e9, K, False)
    assert is_held(r, r, 1e9, K, False)
    assert not is_held(r * (1 - 1e-12), r, 0.0, K, False)
    assert not is_held(r * (1 - 1e-12), r, 0.0, K, True)
    # a deformable bubble exactly the vessel's size has no cylinder to grip with
    assert not is_held(r, r, 0.0, K, True)
    # without stiction nothing deformable holds against any flow
    assert not is_held(a, r, 1e-9, 0.0, True)


def test_bifurcation_weights():
    theta = np.linspace(0, math.pi, 7, endpoint=False)
    w_a, w_b = bifurcation_weights(theta, 1.0)
    assert np.allclose(w_a + w_b, 1.0)
    assert w_a[0] == 1.0
    assert np.all(np.diff(w_a) < 0)
    neutral = bifurcation_weights(theta, 0.0)
    assert np.all(neutral[0] == 0.5) and np.all(neutral[1] == 0.5)


def test_choose_is_proportional_and_never_picks_zero():
    wf = np.array([1.0, 0.0, 3.0])
    u = (np.arange(40000) + 0.5) / 40000
    picks = np.array([choose(x, wf, wf) for x in u])
    assert not np.any(picks == 1)
    assert np.count_nonzero(picks == 0) == 10000
    # every weighted flow zero: choose by flow alone
    assert choose(0.9, np.zeros(2), np.array([0.0, 2.0])) == 1
    assert choose(0.5, np.zeros(2), np.zeros(2)) == -1
