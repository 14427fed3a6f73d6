import pytest

import embolus


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"deformable": False, "buoyancy": 0.0, "thresholds": (5.0, 30.0)},
        {"distribution": "lognormal", "median": 0.02, "sigma": 0.7, "r_max": 0.3},
        {"emboli": "examples/emboli.csv"},
        {"tree": "examples/tree.csv", "up": (0.0, 1.0, 0.0)},
        {"pressure_trace": "examples/pressure_record.csv", "dissolution": "deformed"},
    ],
)
def test_a_saved_scenario_reads_back_as_itself(changes):
    s = embolus.Scenario().replace(**changes)
    assert embolus.Scenario.from_dict(s.to_dict()) == s


def test_r_mean_means_uniform_from_zero_to_twice_it():
    s = embolus.Scenario().replace(r_mean=0.1)
    assert (s.distribution, s.r_min, s.r_max) == ("uniform", 0.0, 0.2)
