"""The network side of a run on an anatomy: the exact solve after every change, and emboli in the arteries.

:class:`embolus.simulation.Simulation` runs the territory trees in the compiled engine (one
forest, :class:`embolus.engine.Forest`) and hands the network to a :class:`NetworkRun`:

* before each step with arrivals, the new emboli travel through the network (from the inlets
  in proportion to their flow, or from one named vessel) following the signed flows, and each
  enters the root of the territory it reaches;
* whenever a territory's root conductance changes (a blockage in its tree appears or clears),
  the engine stops, the network is solved exactly (:func:`embolus.network.solve`) and every
  tree's root pressure is updated before the step goes on; held emboli everywhere then see the
  new pressures (the engine drops its cached pressure drops);
* the flow in every network vessel is logged at each solve, so it is known at every step.

The dense solve stays in NumPy, outside the compiled loop: inside Numba ``np.linalg.solve``
needs SciPy, which embolus keeps out of its start-up (docs/anatomy.md, "Design").
"""

from __future__ import annotations

import warnings

import numpy as np

from . import engine, network
from .physics import is_held
from .routing import choose
from .units import MM, mmhg_to_pa


class NetworkHoldSkipped(UserWarning):
    """An embolus would be held in a network vessel that roots no territory; it passed on (not yet modelled)."""


class NetworkRun:
    """The network of one :class:`~embolus.simulation.Simulation` on an anatomy (see the module docs)."""

    def __init__(self, sim, net: network.Network):
        sc = sim.scenario
        self.sim = sim
        self.net = net
        self.g_vessel = network.conductances(net, sc.viscosity)
        self.outlet = net.outlet
        n_t = len(net.territories)
        self.roots = np.arange(1, n_t + 1, dtype=np.int64)
        self.tree_node = np.array([net.frm[t.vessel] for t in net.territories], dtype=np.int64)
        self.inlet = None if sc.inlet in (None, "aorta") else net.vessel_index(sc.inlet)
        self.inlet_vessels = net.inlet_vessels()
        self.p_cap = sim._prep.params.p_cap
        self.varying = (sc.pressure_trace is not None or sc.pulse_amplitude > 0.0
                        or any(t is not None for t in net.inlet_trace))
        self.incident = [np.flatnonzero((net.frm == i) | (net.to == i)) for i in range(len(net.nodes))]
        self.p_mmhg = np.zeros((0, len(net.inlets)))
        self.log_k: list[int] = []
        self.log_flow: list[np.ndarray] = []
        self.log_p: list[np.ndarray] = []
        self.skipped = 0
        self.solved_p = None
        self.sol = None

    # pressures of the inlets per step
    def reserve(self, steps: int) -> None:
        have = self.p_mmhg.shape[0]
        if steps > have:
            cap = max(steps, 2 * have)
            self.p_mmhg = np.concatenate((self.p_mmhg, network.inlet_pressures(self.net, self.sim.scenario, cap, have)))

    def solve(self, k: int) -> None:
        """Solve the network for step ``k``'s inlet pressures and the trees' current conductances."""
        sim = self.sim
        fo = sim._forest
        G = sim._flow.G
        p_in = mmhg_to_pa(self.p_mmhg[k])
        sol = network.solve(self.net, self.g_vessel, G[self.roots], p_in, self.p_cap)
        fo.p_root[:] = sol.pressure[self.tree_node]
        fo.z_root[:] = sol.z
        sim._c[engine.VERSION] += 1
        sim._c[engine.DIRTY] = 0
        self.solved_p = self.p_mmhg[k]
        self.sol = sol
        if self.log_k and self.log_k[-1] == k:
            self.log_flow[-1], self.log_p[-1] = sol.flow, sol.pressure
        else:
            self.log_k.append(k)
            self.log_flow.append(sol.flow)
            self.log_p.append(sol.pressure)

    # emboli in the arteries
    def _uniform(self) -> float:
        sim = self.sim
        c = sim._c
        if c[engine.U_POS] >= sim._uniforms.values.shape[0]:
            sim._uniforms.refill(int(c[engine.U_POS]), 4 * sim._paths.depth1)
            c[engine.U_POS] = 0
        u = float(sim._uniforms.values[c[engine.U_POS]])
        c[engine.U_POS] += 1
        return u

    def _pick(self, candidates: np.ndarray, outflow: np.ndarray) -> int:
        """One of ``candidates`` in proportion to its outflow; a draw only where there is a choice."""
        fl = np.maximum(outflow, 0.0)
        if candidates.shape[0] < 2:
            return int(candidates[0]) if candidates.shape[0] and fl[0] > 0.0 else -1
        i = choose(self._uniform(), fl, fl)
        return -1 if i < 0 else int(candidates[i])

    def _outflow(self, node: int, vessels: np.ndarray) -> np.ndarray:
        """Flow from ``node`` into each of ``vessels``."""
        q = self.sol.flow[vessels]
        return np.where(self.net.frm[vessels] == node, q, -q)

    def route(self, e: int) -> None:
        """Send embolus ``e`` (arriving now) through the network to a territory root (``entry``)."""
        net, flow = self.net, self.sol.flow
        if self.inlet is None:
            cand = self.inlet_vessels
            at = np.where(np.isin(net.frm[cand], net.inlets), net.frm[cand], net.to[cand])
            v = self._pick(cand, np.where(net.frm[cand] == at, flow[cand], -flow[cand]))
        else:
            v = self.inlet
        a = float(self.sim._emb.a0[e])
        par = self.sim._prep.params
        seen = 0
        while v >= 0 and self.outlet[v] < 0:
            r = float(net.radius_mm[v]) * MM
            if a >= r and (not par.deformable or is_held(a, r, self._drop_blocked(v), par.stiction, True)):
                self.skipped += 1
            node = net.to[v] if flow[v] >= 0.0 else net.frm[v]
            cand = self.incident[node]
            cand = cand[cand != v]
            v = self._pick(cand, self._outflow(node, cand))
            seen += 1
            if seen > 4 * net.n_vessels:  # flows on a loop cannot circulate; a guard against rounding
                v = -1
        if v < 0:  # nothing flows on (every tree blocked): it enters the first territory, blocked as it is
            v = int(np.flatnonzero(self.outlet >= 0)[0])
        self.sim._emb.entry[e] = self.roots[self.outlet[v]]

    def _drop_blocked(self, v: int) -> float:
        """The pressure drop over network vessel ``v`` with ``v`` blocked, Pa."""
        g = self.g_vessel.copy()
        g[v] = 0.0
        sim = self.sim
        s = network.solve(self.net, g, sim._flow.G[self.roots], mmhg_to_pa(self.solved_p), self.p_cap)
        return abs(float(s.pressure[self.net.frm[v]] - s.pressure[self.net.to[v]]))

    # the loop
    def run(self, target: int, progress) -> None:
        """Run steps until ``target`` (or the run is over), solving the network after every change."""
        sim = self.sim
        c = sim._c
        emb = sim._emb
        while c[engine.K] < target and not sim.idle:
            k = int(c[engine.K])
            if c[engine.RESUME] == 0:  # a step begins
                k_stop = min(target, k + 1 if self.varying else k + sim.CHUNK)
                sim._reserve(k_stop)
                self.reserve(k_stop)
                if self.sol is None or not np.array_equal(self.p_mmhg[k], self.solved_p):
                    self.solve(k)
                nxt = int(c[engine.NEXT])
                m = emb.arrival.shape[0]
                while nxt < m and emb.arrival[nxt] == k:
                    self.route(nxt)
                    nxt += 1
                if nxt < m:
                    k_stop = min(k_stop, max(int(emb.arrival[nxt]), k + 1))
            else:
                k_stop = k + 1
            code = sim._engine(k_stop)
            if code == engine.FINISHED:
                break
            if code == engine.NEED_NETWORK:
                self.solve(int(c[engine.K]))
            elif code == engine.STOPPED and progress is not None:
                progress(int(c[engine.K]), target)
        if self.skipped:
            warnings.warn(f"{self.skipped} emboli would have been held in a network vessel that roots no territory; "
                          "holds there are not modelled yet, so they passed on (docs/anatomy.md)", NetworkHoldSkipped,
                          stacklevel=3)
            self.skipped = 0

    def flows(self, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The flow in every network vessel (m^3/s) and every node's pressure (Pa) at the end of each step."""
        k = np.asarray(self.log_k, dtype=np.int64)
        idx = np.searchsorted(k, np.arange(steps), side="right") - 1
        idx = np.maximum(idx, 0)
        if not self.log_flow:
            return np.zeros((steps, self.net.n_vessels)), np.zeros((steps, len(self.net.nodes)))
        return np.asarray(self.log_flow)[idx], np.asarray(self.log_p)[idx]
