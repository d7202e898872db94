"""Analytic results the cases are checked against (METHOD.md §7-§9; CASES.md)."""

import numpy as np

__all__ = ["paraboloid_height", "rigid_rotation_pressure", "sloshing_period"]


def paraboloid_height(r, *, h0: float, omega: float, r0: float, g: float):
    """Free surface of liquid in rigid rotation in a cylinder, volume conserved (seed eq. 27):
    z(r) = h0 + Omega^2 (2 r^2 - r0^2) / (4 g)  [m]; r, h0, r0 in m, omega in rad/s, g in m/s^2."""
    r = np.asarray(r, dtype=float)
    return h0 + omega**2 * (2.0 * r**2 - r0**2) / (4.0 * g)


def rigid_rotation_pressure(r, z, *, h0: float, omega: float, r0: float, g: float, rho: float):
    """P = rho g (z_s(r) - z) [Pa] under the paraboloid of :func:`paraboloid_height` (gauge 0 at the surface)."""
    return rho * g * (paraboloid_height(r, h0=h0, omega=omega, r0=r0, g=g) - np.asarray(z, dtype=float))


def sloshing_period(width: float, depth: float, g: float, mode: int = 1) -> float:
    """Linear sloshing period of mode n in a rectangular tank: 2 pi / sqrt(g k tanh(k H)), k = n pi / W [s]."""
    k = mode * np.pi / width
    return float(2.0 * np.pi / np.sqrt(g * k * np.tanh(k * depth)))
