"""Write the small example input files of docs/clinical.md (seeded; run from the repository root).

    python examples/make_examples.py

They are synthetic, made to show the file formats, not measurements of a patient:
- emboli.csv: 600 emboli over a 2-hour operation, in three bursts (cannulation, cross-clamp,
  clamp release) over a light background, with diameters from the chung2015 size preset.
- sizes.csv: 200 measured diameters, for ``--empirical``.
- pressure_step.csv: the inlet pressure held at 50 mmHg, raised to 100 mmHg at 40 min.
- pressure_record.csv: a mean arterial pressure record, one sample a minute, 75 mmHg with
  a dip to 50 mmHg at the cross-clamp and slow drifts.
"""

from __future__ import annotations

import numpy as np

from embolus.presets import SIZE_PRESETS

rng = np.random.default_rng(2015)
preset = SIZE_PRESETS["chung2015"]


def diameters_um(n):
    return np.round(2000 * preset["median"] * np.exp(preset["sigma"] * rng.standard_normal(n)), 1)


def write(path, header, columns, fmt, comment):
    with open(path, "w") as fh:
        fh.write(f"# {comment}\n")
        np.savetxt(fh, np.column_stack(columns), fmt=fmt, delimiter=",", header=header, comments="")


bursts = [(300.0, 60.0, 150), (1800.0, 120.0, 200), (4800.0, 90.0, 200)]  # centre s, spread s, count
times = np.concatenate([c + s * rng.standard_normal(k) for c, s, k in bursts] + [rng.uniform(0, 7200, 50)])
times = np.sort(np.clip(np.round(times, 2), 0.0, None))
write("examples/emboli.csv", "time_s,diameter_um", [times, diameters_um(times.shape[0])], ["%.2f", "%.1f"],
      "synthetic emboli record (examples/make_examples.py): time of detection, s; diameter, um")
write("examples/sizes.csv", "diameter_um", [diameters_um(200)], ["%.1f"],
      "synthetic embolus sizes (examples/make_examples.py): diameter, um")
write("examples/pressure_step.csv", "time_s,pressure_mmhg", [[0.0, 2400.0, 2460.0, 20000.0], [50.0, 50.0, 100.0, 100.0]],
      ["%g", "%g"], "inlet pressure 50 mmHg, raised to 100 mmHg over one minute at 40 min")
t = np.arange(0.0, 3 * 3600.0 + 1, 60.0)
p = 75 + 5 * np.sin(2 * np.pi * t / 2700) - 25 * np.exp(-0.5 * ((t - 1800) / 300) ** 2)
write("examples/pressure_record.csv", "time_s,pressure_mmhg", [t, np.round(p, 1)], ["%g", "%.1f"],
      "synthetic mean arterial pressure, one sample a minute (examples/make_examples.py)")
