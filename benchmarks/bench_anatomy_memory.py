"""The whole-brain run of bench_anatomy.py, with this machine's first touch of memory measured apart.

    python benchmarks/bench_anatomy_memory.py

This machine (a Firecracker VM) returns memory that has been free for a couple of seconds to its
host, and touching it again costs about 0.4 GB/s (BENCHMARKS.md, "Building the tree"). The script
first touches as much memory as the run's peak (2.9 GiB) and times that alone, then runs the
whole brain at once on that memory, and once more after a pause long enough for the memory to go
back. One core, the paper's terminal size, 1500 emboli, seed 2013.
"""
import os
import time

import numpy as np

import embolus
import embolus.simulation as S
from embolus.simulation import Simulation, tree_for


def run(sc) -> str:
    S._cached_forest.cache_clear()
    t0 = time.perf_counter()
    tree = tree_for(sc)
    t1 = time.perf_counter()
    sim = Simulation(sc, seed=2013, tree=tree)
    t2 = time.perf_counter()
    sim.finish()
    t3 = time.perf_counter()
    sim.result()
    t4 = time.perf_counter()
    return f"build {t1 - t0:.2f} s, set-up {t2 - t1:.2f} s, run {t3 - t2:.2f} s, result {t4 - t3:.2f} s: {t4 - t0:.2f} s"


def main():
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    embolus.simulate(embolus.Scenario(anatomy="willis", terminal_radius=0.2, n_emboli=20), seed=1)  # compile
    t = time.perf_counter()
    touched = np.ones(int(2.9 * 2**30) // 8)
    print(f"touching 2.9 GiB of fresh memory: {time.perf_counter() - t:.2f} s")
    del touched
    sc = embolus.Scenario(anatomy="willis", n_emboli=1500)
    print("whole brain on memory touched just before:", run(sc))
    time.sleep(5)
    print("whole brain again, after 5 s:             ", run(sc))


if __name__ == "__main__":
    main()
