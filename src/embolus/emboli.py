"""The shower of emboli and the random choices of a run, drawn from seeded streams.

A run's randomness comes from four independent streams, children of the member's
``SeedSequence``: arrival times, sizes, bifurcation angles, and routing draws. So a
change in one (say, a fixed list of measured emboli) leaves the others as they were.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .inputs import load_emboli, load_sizes
from .physics import bifurcation_weights, first_child_weight

STREAMS = ("arrival", "size", "angle", "route")


def member_seed(seed: int, member: int) -> np.random.SeedSequence:
    """Child ``member`` of ``SeedSequence(seed)``, built directly."""
    return np.random.SeedSequence(seed, spawn_key=(member,))


def streams(seed: int, member: int) -> dict[str, np.random.Generator]:
    """The run's generators, one per name in :data:`STREAMS`."""
    children = member_seed(seed, member).spawn(len(STREAMS))
    return {name: np.random.Generator(np.random.PCG64(ss)) for name, ss in zip(STREAMS, children)}


def steps_at_or_after(times: np.ndarray, dt: float) -> np.ndarray:
    """Index of the first step at time >= each of ``times`` (steps at 0, dt, 2 dt, ...)."""
    k = np.ceil(np.asarray(times, dtype=float) / dt).astype(np.int64)
    return k - ((k > 0) & ((k - 1) * dt >= times))


def first_step(t_start: float, dt: float) -> int:
    """Index of the first step at time >= t_start (steps at 0, dt, 2 dt, ...)."""
    return int(steps_at_or_after(np.array([t_start]), dt)[0])


def arrival_steps(n: int, rate: float, dt: float, t_start: float, rng: np.random.Generator) -> np.ndarray:
    """Step of entry of each of ``n`` emboli: Poisson(rate dt) per step from t_start, until n have entered."""
    k0 = first_step(t_start, dt)
    lam = rate * dt
    counts = np.zeros(0, dtype=np.int64)
    total = 0
    while total < n:
        more = rng.poisson(lam, size=int((n - total) / lam * 1.1) + 16)
        counts = np.concatenate((counts, more))
        total += int(more.sum())
    steps = np.repeat(k0 + np.arange(counts.shape[0], dtype=np.int64), counts)
    return steps[:n]


def radii(scenario, rng: np.random.Generator) -> np.ndarray:
    """Initial radius (mm) of each embolus from the scenario's size distribution."""
    n = scenario.n_emboli
    if scenario.distribution == "uniform":
        return rng.uniform(scenario.r_min, scenario.r_max, n)
    if scenario.distribution == "fixed":
        return np.full(n, scenario.radius)
    if scenario.distribution == "empirical":
        return rng.choice(load_sizes(scenario.size_file), n)
    return scenario.median * np.exp(scenario.sigma * rng.standard_normal(n))


def routing_weights(child_start: np.ndarray, buoyancy: float, rng: np.random.Generator, directions=None, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Each vessel's routing weight as a child (MODEL.md section 4).

    At each bifurcation, in vessel order, theta ~ U[0, pi) gives the first child
    w_A = (1 + A_g cos theta) / 2 and the second 1 - w_A; k children other than two share 1/k.
    With ``directions`` (each vessel's unit direction, (n, 3)) the geometry replaces theta:
    see :func:`geometric_weights`.
    """
    if directions is not None:
        return geometric_weights(child_start, buoyancy, directions, up)
    n = child_start.shape[0] - 1
    half = (n - 1) // 2
    w = np.empty(n)
    w[0] = 1.0
    if n % 2 == 1 and child_start[0] == 1 and bool(np.all(np.diff(child_start[: half + 1]) == 2)):
        # a full binary tree: vessel j < half has the children 2j + 1 and 2j + 2, the rest are terminals
        if buoyancy > 0.0:
            w_a = rng.uniform(0.0, math.pi, half)
            first_child_weight(w_a, buoyancy, out=w_a)
            w[1::2] = w_a
            np.subtract(1.0, w_a, out=w[2::2])
        else:
            w[1:] = 0.5
        return w
    counts = np.diff(child_start)
    k = counts[counts > 0]
    w[1:] = np.repeat(1.0 / k, k)
    if buoyancy > 0.0:
        bif = child_start[:-1][counts == 2]
        w_a, w_b = bifurcation_weights(rng.uniform(0.0, math.pi, bif.shape[0]), buoyancy)
        w[bif] = w_a
        w[bif + 1] = w_b
    return w


def geometric_weights(child_start: np.ndarray, buoyancy: float, directions: np.ndarray, up) -> np.ndarray:
    """w_c = (1 + A_g u . d_c) / sum over the siblings of (1 + A_g u . d), u the unit vector ``up``.

    Siblings whose raw weights are all zero (every one pointing straight down at A_g = 1)
    share 1/k. With two children for which u . d_B = -u . d_A this is the paper's
    w_A = (1 + A_g cos theta) / 2, theta the angle between child A and u (docs/trees.md).
    """
    counts = np.diff(child_start)
    n = counts.shape[0]
    u = np.asarray(up, dtype=np.float64)
    raw = np.maximum(1.0 + buoyancy * (directions @ (u / np.linalg.norm(u))), 0.0)
    parent = np.repeat(np.arange(n), counts)
    total = np.bincount(parent, weights=raw[1:], minlength=n)[parent]
    w = np.ones(n)
    with np.errstate(invalid="ignore", divide="ignore"):
        w[1:] = np.where(total > 0.0, raw[1:] / total, 1.0 / counts[parent])
    return w


class Shower(NamedTuple):
    arrival: np.ndarray  # step of entry
    radius_mm: np.ndarray  # initial radius, mm


def shower(scenario, rngs) -> Shower:
    """The emboli of a run: measured (``scenario.emboli``) or drawn from the arrival and size streams."""
    if scenario.emboli is not None:
        times, radius_mm = load_emboli(scenario.emboli)
        return Shower(steps_at_or_after(times, scenario.dt), np.array(radius_mm))
    return Shower(
        arrival_steps(scenario.n_emboli, scenario.rate, scenario.dt, scenario.t_start, rngs["arrival"]),
        radii(scenario, rngs["size"]),
    )
