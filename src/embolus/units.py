"""Conversions between the paper's units at the user's edge and SI inside the engine."""

MMHG = 133.322  # Pa per mmHg
MM = 1e-3  # m per mm
MIN = 60.0  # s per min


def mmhg_to_pa(p_mmhg: float) -> float:
    return p_mmhg * MMHG


def m_to_si(m_min_per_mm2: float) -> float:
    """Dissolution constant from min/mm^2 to s/m^2."""
    return m_min_per_mm2 * MIN / (MM * MM)
