"""Embolus physics: dissolution, the hold test and the routing weights.

Small pure functions, compiled so that the engine can call them; they are just as
callable from Python. All arguments are SI (m, Pa, s, s/m^2) unless a name says otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from .numba_config import jit

FOUR_THIRDS_PI = 4.0 / 3.0 * math.pi


def lifetime(a0, m):
    """Time (s) for a spherical bubble of initial radius ``a0`` (m) to dissolve; arrays work.

    Branger & Eckmann at aspect ratio X = 0: T = 4 pi m a0^2, with ``m`` in s/m^2
    (97.5 min/mm^2 for air is 5.85e9 s/m^2).
    """
    return 4.0 * math.pi * m * a0 * a0


@jit
def radius_at_age(a0, age, life):
    """Radius (m) at ``age`` (s) of a bubble of initial radius ``a0`` (m) and lifetime ``life`` (s).

    a = a0 sqrt(1 - age / T); zero once ``age >= life`` (the bubble is gone).
    """
    if age >= life:
        return 0.0
    return a0 * math.sqrt(1.0 - age / life)


@jit
def cylinder_length(a, r):
    """Length (m) of the cylindrical part of a bubble of radius ``a`` squeezed into a vessel of radius ``r``.

    Lc = (V - 4/3 pi r^3) / (pi r^2), with V = 4/3 pi a^3; meaningful for a >= r.
    """
    return (FOUR_THIRDS_PI * a * a * a - FOUR_THIRDS_PI * r * r * r) / (math.pi * r * r)


@jit
def is_held(a, r, dp, stiction, deformable):
    """Whether an embolus of radius ``a`` (m) is held in a vessel of radius ``r`` (m).

    ``dp`` (Pa) is the pressure drop over the stationary embolus, ``stiction`` K (Pa).
    A bubble that fits (a < r) is never held. A rigid sphere with a >= r is held. A
    deformable bubble with a >= r is held when pi r^2 dp < 2 K pi r Lc.
    """
    if a < r:
        return False
    if not deformable:
        return True
    return math.pi * r * r * dp < 2.0 * stiction * math.pi * r * cylinder_length(a, r)


def bifurcation_weights(theta, buoyancy):
    """Routing weights (w_A, w_B) of a bifurcation at angle ``theta`` (rad) for buoyancy A_g in [0, 1].

    w_A = (1 + A_g cos theta) / 2 and w_B = 1 - w_A. Works on scalars and arrays.
    """
    w_a = (1.0 + buoyancy * np.cos(theta)) / 2.0
    return w_a, 1.0 - w_a


@jit
def choose(u, weighted_flow, flow):
    """Index picked by a uniform draw ``u`` in [0, 1): proportional to ``weighted_flow``.

    Where every weighted flow is zero, proportional to ``flow``; -1 if there is no flow at all.
    A choice with zero weight is never picked.
    """
    p = weighted_flow
    total = 0.0
    for i in range(p.shape[0]):
        total += p[i]
    if not total > 0.0:
        p = flow
        total = 0.0
        for i in range(p.shape[0]):
            total += p[i]
        if not total > 0.0:
            return -1
    target = u * total
    cum = 0.0
    last = -1
    for i in range(p.shape[0]):
        if p[i] > 0.0:
            cum += p[i]
            last = i
            if target < cum:
                return i
    return last
