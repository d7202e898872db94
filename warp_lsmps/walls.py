"""Walls as one layer of wall nodes inside the least squares (METHOD.md §5.1 option 3).

Every wall is a straight line in the planar or meridional plane. Its nodes sit at
``p0 + (k + 1/2) l0 t`` (so none lands on a corner), carry the outward normal (from the fluid
into the wall), the wall velocity as Dirichlet data for the velocity stencils, and Neumann
pressure data g_w for the pressure stencil (§5.2). Nodes past the contact point of the free
surface (in the gas) are inactive.
"""

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import copies, scratch
from .buffers import constant
from .kernels import integrate as kint
from .launches import launch

__all__ = ["WallLine", "WallNodes", "wall_nodes", "wall_bands", "wall_clearance", "SLIP_MODES", "SLIP_BAND"]

SLIP_MODES = ("none", "band", "full")
#: Width of the free-slip band below a contact point, in l0 (METHOD.md §5.3).
SLIP_BAND = 3.0


@dataclass(frozen=True)
class WallLine:
    """A straight wall from ``p0`` to ``p1`` [m].

    Attributes:
        p0, p1: end points in the (x, y) or (r, z) plane [m].
        normal: outward unit normal (pointing from the fluid into the wall).
        velocity: in-plane wall velocity [m/s] (tangential motion of a lid, 0 for fixed walls).
        name: label used in diagnostics.
        omega: rotation rate about the z axis [rad/s] (axisymmetric): swirl u_theta = omega r.
        swirl_slip: free-slip for the swirl too, d u_theta / d n = 0 instead of u_theta = omega r:
            the free-slip lids of Taylor-Couette (METHOD.md §6.5(3)). Only for fixed walls normal
            to z, where d u_theta / d z = 0 is the zero-shear condition (on a wall normal to r it
            would be d (u_theta / r) / d r = 0, which this Neumann row does not impose).
        slip: ``"none"`` (no-slip), ``"band"`` (free-slip for the tangential velocity within
            ``SLIP_BAND`` l0 below a contact point, so the contact line can slide; METHOD.md §5.3)
            or ``"full"`` (free-slip everywhere).
        swirl_ramp: ``(u0 [m/s], length [m])``: an extra swirl u0 (1 - s / length) over the first
            ``length`` of the wall from p0 (s the arclength), e.g. the bottom of a rotating rod
            ramped from Omega a to 0 over 2 l0 (METHOD.md §5.3, corner rotating rod / fixed bottom);
            ``None`` for none.
    """

    p0: tuple[float, float]
    p1: tuple[float, float]
    normal: tuple[float, float]
    velocity: tuple[float, float] = (0.0, 0.0)
    name: str = "wall"
    slip: str = "band"
    omega: float = 0.0
    swirl_slip: bool = False
    swirl_ramp: tuple[float, float] | None = None

    def __post_init__(self):
        if not np.isfinite(self.omega):
            raise ValueError(f"wall {self.name!r}: omega must be a finite rotation rate in rad/s; got {self.omega!r}")
        if self.slip not in SLIP_MODES:
            raise ValueError(f"wall {self.name!r}: slip must be one of {SLIP_MODES}; got {self.slip!r}")
        if self.swirl_slip and (self.omega != 0.0 or abs(self.normal[0]) > 1e-12):
            raise ValueError(f"wall {self.name!r}: swirl_slip needs a fixed wall (omega = 0) with a normal along z; got omega = {self.omega!r}, normal = {self.normal!r}")
        if self.swirl_ramp is not None:
            u0, length = self.swirl_ramp
            if not (np.isfinite(u0) and np.isfinite(length) and length > 0):
                raise ValueError(f"wall {self.name!r}: swirl_ramp must be (u0 finite m/s, length > 0 m); got {self.swirl_ramp!r}")
        t = np.subtract(self.p1, self.p0)
        if np.linalg.norm(t) <= 0:
            raise ValueError(f"wall {self.name!r}: p0 and p1 must differ")
        if abs(np.linalg.norm(self.normal) - 1.0) > 1e-9 or abs(np.dot(t, self.normal)) > 1e-9 * np.linalg.norm(t):
            raise ValueError(f"wall {self.name!r}: normal must be a unit vector perpendicular to p1 - p0")

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.subtract(self.p1, self.p0)))

    @property
    def tangent(self) -> np.ndarray:
        return np.subtract(self.p1, self.p0) / self.length


@dataclass
class WallNodes:
    """Host arrays of all wall nodes: positions, normals, in-plane velocity, swirl, owning wall, arclength."""

    x: np.ndarray
    normal: np.ndarray
    velocity: np.ndarray
    swirl: np.ndarray
    wall: np.ndarray
    s: np.ndarray

    def __len__(self) -> int:
        return len(self.x)


def wall_nodes(walls: list[WallLine], l0: float) -> WallNodes:
    """Discretise the walls at spacing ``l0`` (nodes at (k + 1/2) l0 along each wall)."""
    if not walls:
        empty = np.zeros((0, 2))
        return WallNodes(empty, empty.copy(), empty.copy(), np.zeros(0), np.zeros(0, dtype=int), np.zeros(0))
    xs, ns, vs, ws, ss, sw = [], [], [], [], [], []
    for k, w in enumerate(walls):
        m = max(1, int(round(w.length / l0)))
        s = (np.arange(m) + 0.5) * (w.length / m)
        x = np.asarray(w.p0) + s[:, None] * w.tangent
        xs.append(x)
        swirl = w.omega * x[:, 0]
        if w.swirl_ramp is not None:
            u0, length = w.swirl_ramp
            swirl = swirl + u0 * np.clip(1.0 - s / length, 0.0, None)
        sw.append(swirl)
        ns.append(np.tile(w.normal, (m, 1)))
        vs.append(np.tile(w.velocity, (m, 1)))
        ws.append(np.full(m, k))
        ss.append(s)
    return WallNodes(np.vstack(xs), np.vstack(ns), np.vstack(vs), np.concatenate(sw), np.concatenate(ws), np.concatenate(ss))


_WALL_ARRAYS: dict = {}  # (walls tuple, device name) -> _wall_arrays' list (the walls are frozen)


def _wall_arrays(walls: list[WallLine], device) -> list:
    """The band kernels' wall arrays (p0, normal, tangent: ``vec2d``; length: ``float64``) on
    ``device``, uploaded once per wall geometry and device (:func:`warp_lsmps.buffers.constant`;
    read-only in every kernel). Kept per tuple of walls and device: the lines are frozen, and
    building the key of every array (tangents, lengths) cost ~0.5 ms of the L/20 dam break's
    ~16 ms CPU step, called five times a step."""
    if len(walls) > 31:
        raise ValueError(f"at most 31 wall lines are supported by the band kernels; got {len(walls)}")
    try:
        key = (tuple(walls), str(wp.get_device(device)))
        got = _WALL_ARRAYS.get(key)
    except TypeError:  # a wall with an unhashable field (numpy end points): not kept
        key = got = None
    if got is None:
        vec = lambda vs: constant([tuple(float(c) for c in v) for v in vs], wp.vec2d, device)  # noqa: E731
        got = [vec(w.p0 for w in walls), vec(w.normal for w in walls), vec(w.tangent for w in walls), constant([w.length for w in walls], wp.float64, device)]
        if key is not None:
            if len(_WALL_ARRAYS) >= 64:  # bounded: a long parameter sweep starts over
                _WALL_ARRAYS.clear()
            _WALL_ARRAYS[key] = got
    return list(got)


def wall_bands(points: np.ndarray, walls: list[WallLine], d_lo: float, d_hi: float, s_pad: float, device=None) -> np.ndarray:
    """Per point, a bit mask of the wall lines k (bit k) in whose band it lies: d_lo < d < d_hi and
    -s_pad < s < length + s_pad, d [m] the distance from the line on the fluid side (negative
    behind the wall) and s [m] the arclength from p0 (kernel ``wall_bands``, on ``device``).
    E.g. the points within r_e in front of a wall (its shifting ghosts, METHOD.md §3.3):
    (0, r_e, r_e); more than a depth behind it: (-inf, -depth, 0)."""
    n = len(points)
    if n == 0 or not walls:
        return np.zeros(n, dtype=np.int32)
    device = wp.get_device(device)
    x = wp.array(np.ascontiguousarray(points, dtype=np.float64), dtype=wp.vec2d, device=device)
    bits = wp.empty(n, dtype=wp.int32, device=device)
    launch(kint.wall_bands, n, inputs=[x, *_wall_arrays(walls, device), float(d_lo), float(d_hi), float(s_pad)], outputs=[bits], device=device)
    return bits.numpy()


def count_escaped(x: wp.array, walls: list[WallLine], depth: float, lo, hi, device, out: wp.array | None = None) -> int | None:
    """How many of the points ``x`` (``wp.array(vec3d)`` on ``device``) lie more than ``depth`` [m]
    behind a wall line (as :func:`warp_lsmps.validation.behind_walls`) or outside the box
    ``lo <= x <= hi`` [m] (per axis; infinite bounds leave an axis open): one integer to the host.
    ``out``: a one-element int32 device array (zeroed by the caller) that takes the count
    instead, and nothing is returned (no copy to the host: the caller reads it with others)."""
    n = x.shape[0]
    if n == 0:
        return 0 if out is None else None
    device = wp.get_device(device)
    counter = wp.zeros(1, dtype=wp.int32, device=device) if out is None else out
    lo, hi = (wp.vec2d(float(v[0]), float(v[1])) for v in (lo, hi))
    launch(kint.count_escaped, n, inputs=[x, *_wall_arrays(list(walls), device), -np.inf, float(depth), lo, hi], outputs=[counter], device=device)
    return int(counter.numpy()[0]) if out is None else None


def wall_clearance(points: np.ndarray, walls: list[WallLine], clearance: float, device=None) -> np.ndarray:
    """Pushes [m] that keep every point at least ``clearance`` [m] in front of each wall line it
    faces (0 < s < length), the walls in order (kernel ``wall_clearance_push``, on ``device``)."""
    n = len(points)
    if n == 0 or not walls:
        return np.zeros((n, 2))
    device = wp.get_device(device)
    x = scratch.upload(points, wp.vec2d, device)
    push = scratch.empty(n, wp.vec2d, device)
    launch(kint.wall_clearance_push, n, inputs=[x, *_wall_arrays(walls, device), float(clearance)], outputs=[push], device=device)
    return copies.to_host(push)
