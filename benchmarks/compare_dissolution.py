"""The paper's default scenario with spherical and with deformation-aware dissolution.

    python benchmarks/compare_dissolution.py --seeds 10

Prints a Markdown table for docs/clinical.md: mean and standard error over the seeds of
the peak blocked share, the share of end arterioles without flow for >= 10 min, 1 h and
2 h, and the washout. Seeds 1 .. N, member 0, the same seeds in both modes.
"""

from __future__ import annotations

import argparse

import numpy as np

import embolus

ROWS = [
    ("peak blocked (%)", lambda s: 100 * s["peak_blocked_fraction"]),
    ("no flow >= 10 min (%)", lambda s: 100 * s["over_threshold"]["600"]),
    ("no flow >= 1 h (%)", lambda s: 100 * s["over_threshold"]["3600"]),
    ("no flow >= 2 h (%)", lambda s: 100 * s["over_threshold"]["7200"]),
    ("washout (min)", lambda s: s["washout_s"] / 60),
]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    args = p.parse_args(argv)
    modes = ("sphere", "deformed")
    summaries = {m: [embolus.simulate(embolus.Scenario(dissolution=m), seed=s).summary for s in range(1, args.seeds + 1)]
                 for m in modes}
    print(f"| output (mean +- s.e., {args.seeds} seeds) | " + " | ".join(f'`dissolution = "{m}"`' for m in modes) + " |")
    print("| --- | " + " | ".join("---" for _ in modes) + " |")
    for label, get in ROWS:
        cells = []
        for m in modes:
            x = np.array([get(s) for s in summaries[m]])
            cells.append(f"{x.mean():.3g} +- {x.std(ddof=1) / np.sqrt(len(x)):.2g}")
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
