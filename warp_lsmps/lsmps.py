"""Standalone LSMPS operators on any point cloud (METHOD.md §1, §2).

Example::

    import numpy as np
    from warp_lsmps.lsmps import Operators

    l0 = 0.01
    g = (np.arange(20) + 0.5) * l0
    pts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    ops = Operators(pts, l0, geometry="planar", device="cpu")
    f = pts[:, 0] ** 2 + pts[:, 1] ** 2
    lap = ops.laplacian(f)  # 4 everywhere, to round-off

All inputs and outputs are numpy arrays in SI units; the work runs on ``device``.
"""

import numpy as np
import warp as wp

from .cloud import GEOMETRIES, PointKind, make_cloud
from .device import resolve_device
from .kernels import lsmps as kls
from .kernels import lsmps3d as kls3
from .launches import launch
from .neighbors import NeighborSearch
from .stencil import Role, TypeAStencil, TypeBStencil, derivative_names, fallback_counts
from .validation import is_real

__all__ = ["Operators", "GEOMETRIES", "DEFAULT_RE_FACTOR", "RE_FACTOR_RANGE"]

#: Default r_e / l0 (METHOD.md §1.1: 3.1 in 2D, 2.1-2.5 in 3D).
DEFAULT_RE_FACTOR = {"planar": 3.1, "axisymmetric": 3.1, "3d": 2.3}
#: Supported r_e / l0: below 2 a lattice point has too few neighbours for p = 2.
RE_FACTOR_RANGE = (2.0, 5.0)

_AXIS_PARITY = (-1.0, -1.0, 1.0)  # u_r, u_theta odd; u_z even (METHOD.md §2.4)


def _as_points(points, geometry: str) -> np.ndarray:
    dim = 3 if geometry == "3d" else 2
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"points must be a numeric array of shape (N, {dim})") from None
    if p.ndim != 2 or p.shape[1] != dim or p.shape[0] < 1:
        raise ValueError(f"points must have shape (N, {dim}) with N >= 1 for geometry={geometry!r}; got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points must be finite (no NaN or Inf)")
    if geometry == "axisymmetric" and np.min(p[:, 0]) <= 0.0:
        raise ValueError(
            "points[:, 0] is r in axisymmetric mode and must be > 0 (no point on or across the axis, "
            f"METHOD.md §2.4); got min r = {np.min(p[:, 0])!r} m"
        )
    return p


class Operators:
    """LSMPS gradient, Laplacian and divergence on a frozen point cloud.

    Args:
        points: ``(N, 2)`` positions (planar ``(x, y)``, axisymmetric ``(r, z)`` with r > 0) or
            ``(N, 3)`` in 3D [m].
        l0: particle spacing l_0 [m], > 0.
        geometry: ``"planar"``, ``"axisymmetric"`` or ``"3d"``.
        re: influence radius r_e [m]; default 3.1 l0 (2D) or 2.3 l0 (3D); r_e / l0 must lie in
            :data:`RE_FACTOR_RANGE`.
        rs: least-squares scale r_s [m], > 0; default l0 (METHOD.md §1.1).
        neumann: optional boolean mask ``(N,)`` of points that carry normal-derivative data
            ``g = n . grad f`` instead of values when an operator is called with
            ``normal_derivative=`` (METHOD.md §1.4).
        normals: unit normals ``(N, dim)`` at the Neumann points (required with ``neumann``).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``; default the first CUDA device, else the CPU.

    Axisymmetric fields: scalars are even across the axis unless ``parity=-1``; vector fields are
    ``(u_r, u_theta, u_z)`` with ``u_r, u_theta`` odd and ``u_z`` even. Points with ``r < re``
    receive mirror ghosts and use the regularised near-axis forms of METHOD.md §2.4.
    """

    def __init__(self, points, l0: float, geometry: str = "planar", *, re=None, rs=None, neumann=None, normals=None, device=None):
        if geometry not in GEOMETRIES:
            raise ValueError(f"geometry must be one of {GEOMETRIES}; got {geometry!r}")
        if not (isinstance(l0, (int, float, np.floating, np.integer)) and np.isfinite(l0) and l0 > 0):
            raise ValueError(f"l0 must be a finite spacing > 0 m; got {l0!r}")
        self.geometry = geometry
        self.l0 = float(l0)
        self.points = _as_points(points, geometry)
        self.n, self.dim = self.points.shape
        for name, v in (("re", re), ("rs", rs)):
            if v is not None and not is_real(v):  # float() of a string would raise a message without the name
                raise ValueError(f"{name} must be a finite length [m] or None; got {v!r}")
        self.re = DEFAULT_RE_FACTOR[geometry] * self.l0 if re is None else float(re)
        lo, hi = RE_FACTOR_RANGE
        if not (np.isfinite(self.re) and lo <= self.re / self.l0 <= hi):
            raise ValueError(f"re / l0 must lie in [{lo}, {hi}]; got re = {re!r} m with l0 = {l0!r} m")
        self.rs = self.l0 if rs is None else float(rs)
        if not (np.isfinite(self.rs) and self.rs > 0):
            raise ValueError(f"rs must be a finite length > 0 m; got {rs!r}")
        self.neumann = self._check_neumann(neumann, normals)
        self.device = resolve_device(device)

        kinds = np.where(self.neumann, PointKind.WALL, PointKind.FLUID).astype(np.int32) if self.neumann is not None else None
        self.cloud = make_cloud(self.points, geometry, self.re, device=self.device, kinds=kinds, normals=self._normals)
        self._search = NeighborSearch(self.re, self.cloud.dim, device=self.device)
        self.neighbors = self._search.build(self.cloud.x, n_queries=self.n)
        self._value = TypeAStencil(self.cloud, self.neighbors, re=self.re, rs=self.rs)
        self._neumann_stencils = None

    # ------------------------------------------------------------------ validation

    def _check_neumann(self, neumann, normals):
        self._normals = None
        if neumann is None:
            if normals is not None:
                raise ValueError("normals are only used together with a neumann mask")
            return None
        mask = np.asarray(neumann)
        if mask.shape != (self.n,) or mask.dtype != bool:
            raise ValueError(f"neumann must be a boolean mask of shape ({self.n},); got {mask.dtype} {mask.shape}")
        if normals is None:
            raise ValueError("normals (unit vectors at the neumann points) are required with neumann")
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != (self.n, self.dim):
            raise ValueError(f"normals must have shape ({self.n}, {self.dim}); got {nrm.shape}")
        length = np.linalg.norm(nrm[mask], axis=1)
        if not np.all(np.abs(length - 1.0) < 1e-6):
            raise ValueError("normals must be unit vectors (|n| = 1 within 1e-6) at every neumann point")
        self._normals = np.where(mask[:, None], nrm, 0.0)
        return mask

    def _scalar(self, f, name: str) -> np.ndarray:
        a = np.asarray(f, dtype=np.float64)
        if a.shape != (self.n,):
            raise ValueError(f"{name} must have shape ({self.n},); got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite (no NaN or Inf)")
        return a

    def _vector(self, u, name: str) -> np.ndarray:
        width = 3 if self.geometry != "planar" else 2
        a = np.asarray(u, dtype=np.float64)
        if a.shape != (self.n, width):
            hint = " (u_r, u_theta, u_z)" if self.geometry == "axisymmetric" else ""
            raise ValueError(f"{name} must have shape ({self.n}, {width}){hint}; got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite (no NaN or Inf)")
        return a

    @staticmethod
    def _parity(parity) -> float:
        if parity not in (1, -1):
            raise ValueError(f"parity must be +1 (even across the axis) or -1 (odd); got {parity!r}")
        return float(parity)

    @staticmethod
    def _finite(result: np.ndarray, what: str) -> np.ndarray:
        bad = ~np.isfinite(result)
        if np.any(bad):
            raise FloatingPointError(f"{what}: non-finite result at {int(np.count_nonzero(bad.reshape(len(result), -1).any(1)))} points")
        return result

    # ------------------------------------------------------------------ stencils

    def _neumann_parts(self):
        """Type-A stencil with Neumann rows, and type-B fits at the Neumann points themselves."""
        if self._neumann_stencils is None:
            role = np.where(self.neumann, Role.NEUMANN, Role.VALUE).astype(np.int32)
            a = TypeAStencil(self.cloud, self.neighbors, re=self.re, rs=self.rs, role=role, base=self._value)  # only the rows next to a Neumann point reassembled
            idx = np.flatnonzero(self.neumann)
            q = wp.array(self.cloud.x.numpy()[idx], dtype=wp.vec3d, device=self.device)
            b = TypeBStencil(self.cloud, q, self._search.build(self.cloud.x, q), re=self.re, rs=self.rs, role=role)
            self._neumann_stencils = (a, b, idx)
        return self._neumann_stencils

    def _derivatives_wp(self, f: np.ndarray, parity: float, g) -> wp.array:
        if g is None:
            return self._value.apply(f, parity=parity)
        if self.neumann is None:
            raise ValueError("normal_derivative needs an Operators built with neumann= and normals=")
        g = self._scalar(g, "normal_derivative")
        a, b, idx = self._neumann_parts()
        D = a.apply(f, g, parity=parity).numpy()
        D[idx] = b.apply(f, g, parity=parity).numpy()[:, 1:]
        return wp.array(D, dtype=a.vec_type, device=self.device)

    # ------------------------------------------------------------------ public operators

    @property
    def derivative_names(self) -> tuple[str, ...]:
        """Components of :meth:`derivatives` (``r, z`` for ``x, y`` in axisymmetric mode)."""
        return derivative_names(self.cloud.dim)

    def derivatives(self, f, *, parity: int = 1, normal_derivative=None) -> np.ndarray:
        """All first and second derivatives ``(N, 5)`` in 2D or ``(N, 9)`` in 3D (seed eq. 25).

        Args:
            f: field values at the points ``(N,)``.
            parity: +1/-1, value of ``f`` on axis mirror ghosts (axisymmetric only).
            normal_derivative: ``g = n . grad f`` at the Neumann points ``(N,)`` (other entries
                ignored); if given, ``f`` is not used at the Neumann points.
        """
        f = self._scalar(f, "f")
        D = self._derivatives_wp(f, self._parity(parity), normal_derivative).numpy()
        return self._finite(D.reshape(self.n, -1), "derivatives")

    def gradient(self, f, *, parity: int = 1, normal_derivative=None) -> np.ndarray:
        """``grad f``: ``(N, 2)`` (``(d_x, d_y)`` or ``(d_r, d_z)``) or ``(N, 3)``."""
        return self.derivatives(f, parity=parity, normal_derivative=normal_derivative)[:, : self.dim]

    def laplacian(self, f, *, parity: int = 1, normal_derivative=None) -> np.ndarray:
        """Scalar Laplacian: planar/3D ``sum d_ii f``; axisymmetric ``f_rr + f_r/r + f_zz`` (§2.1)."""
        f = self._scalar(f, "f")
        D = self._derivatives_wp(f, self._parity(parity), normal_derivative)
        return self._finite(self._laplacian_of(D), "laplacian")

    def _laplacian_of(self, D: wp.array) -> np.ndarray:
        out = wp.empty(self.n, dtype=wp.float64, device=self.device)
        if self.geometry == "planar":
            launch(kls.planar_laplacian, self.n, inputs=[D], outputs=[out], device=self.device)
        elif self.geometry == "3d":
            launch(kls3.volume_laplacian, self.n, inputs=[D], outputs=[out], device=self.device)
        else:
            launch(kls.axisymmetric_laplacian, self.n, inputs=[D, self.cloud.x], outputs=[out], device=self.device)
        return out.numpy()

    def _reduced(self, u_c: np.ndarray) -> wp.array:
        """D of the even reduced field phi = u_c / r (METHOD.md §2.4)."""
        return self._value.apply(u_c / self.points[:, 0], parity=1.0)

    def divergence(self, u) -> np.ndarray:
        """``div u``; axisymmetric ``d_r u_r + u_r/r + d_z u_z`` (regularised for r < re, §2.4).

        Args:
            u: ``(N, 2)`` planar, ``(N, 3)`` in 3D, or ``(N, 3)`` = ``(u_r, u_theta, u_z)`` axisymmetric.
        """
        u = self._vector(u, "u")
        if self.geometry != "axisymmetric":
            div = sum(self._value.apply(u[:, c]).numpy()[:, c] for c in range(self.dim))
            return self._finite(div, "divergence")
        ur = u[:, 0]
        D_ur = self._value.apply(ur, parity=_AXIS_PARITY[0])
        D_uz = self._value.apply(u[:, 2], parity=_AXIS_PARITY[2])
        out = wp.empty(self.n, dtype=wp.float64, device=self.device)
        urw = wp.array(ur, dtype=wp.float64, device=self.device)
        launch(
            kls.axisymmetric_divergence,
            self.n,
            inputs=[D_ur, self._reduced(ur), D_uz, self.cloud.x, urw, wp.float64(self.re)],
            outputs=[out],
            device=self.device,
        )
        return self._finite(out.numpy(), "divergence")

    def vector_laplacian(self, u) -> np.ndarray:
        """Vector Laplacian; axisymmetric components ``nabla^2 u_c - u_c/r^2`` for c = r, theta (§2.1, §2.4).

        Args:
            u: ``(N, 2)`` planar, ``(N, 3)`` in 3D, or ``(u_r, u_theta, u_z)`` axisymmetric.
        Returns:
            array of the same shape as ``u``.
        """
        u = self._vector(u, "u")
        out = np.empty_like(u)
        for c in range(u.shape[1]):
            if self.geometry == "axisymmetric" and c < 2:
                D_u = self._value.apply(u[:, c], parity=_AXIS_PARITY[c])
                res = wp.empty(self.n, dtype=wp.float64, device=self.device)
                uw = wp.array(u[:, c], dtype=wp.float64, device=self.device)
                launch(
                    kls.axisymmetric_vector_laplacian,
                    self.n,
                    inputs=[D_u, self._reduced(u[:, c]), self.cloud.x, uw, wp.float64(self.re)],
                    outputs=[res],
                    device=self.device,
                )
                out[:, c] = res.numpy()
            else:
                out[:, c] = self._laplacian_of(self._value.apply(u[:, c], parity=1.0))
        return self._finite(out, "vector_laplacian")

    def fit(self, f, at, *, parity: int = 1, normal_derivative=None) -> np.ndarray:
        """Type-B fit of value and derivatives at arbitrary points (METHOD.md §1.3).

        Args:
            f: field values at the cloud points ``(N,)``.
            at: query positions ``(Q, dim)`` [m].
            parity: axis parity of ``f`` (axisymmetric). normal_derivative: as in :meth:`derivatives`.
        Returns:
            ``(Q, 6)`` in 2D (``value, d_x, d_y, d_xx, d_xy, d_yy``) or ``(Q, 10)`` in 3D.
        """
        f = self._scalar(f, "f")
        q = np.asarray(at, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.dim or not np.all(np.isfinite(q)):
            raise ValueError(f"at must be a finite array of shape (Q, {self.dim}); got {q.shape}")
        role = None
        g = None
        if normal_derivative is not None:
            if self.neumann is None:
                raise ValueError("normal_derivative needs an Operators built with neumann= and normals=")
            role = np.where(self.neumann, Role.NEUMANN, Role.VALUE).astype(np.int32)
            g = self._scalar(normal_derivative, "normal_derivative")
        qx = np.zeros((q.shape[0], 3))
        qx[:, : self.dim] = q
        qw = wp.array(qx, dtype=wp.vec3d, device=self.device)
        stencil = TypeBStencil(self.cloud, qw, self._search.build(self.cloud.x, qw), re=self.re, rs=self.rs, role=role)
        res = stencil.apply(f, g, parity=self._parity(parity)).numpy().reshape(q.shape[0], -1)
        self.last_fit_flags = stencil.flags
        return self._finite(res, "fit")

    # ------------------------------------------------------------------ diagnostics

    @property
    def flags(self) -> np.ndarray:
        """Fallback flag bits per point (1 regularised, 2 linear, 4 isolated; METHOD.md §1.6)."""
        return self._value.flags

    def fallback_counts(self) -> dict[str, int]:
        """Number of points at which each fallback of METHOD.md §1.6 fired."""
        return fallback_counts(self.flags)

    @property
    def neighbor_counts(self) -> np.ndarray:
        """Neighbours of every point within r_e (mirror ghosts included)."""
        return self.neighbors.counts()
