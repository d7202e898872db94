"""LSMPS stencils: per-neighbour coefficient vectors on a frozen cloud (METHOD.md §1.2–§1.6).

A stencil owns the coefficients ``alpha`` aligned with a CSR neighbour list and applies them to
any field as a sparse product. ``TypeAStencil`` evaluates derivatives at the cloud's real points
(centre value known); ``TypeBStencil`` fits value and derivatives at arbitrary query points.
The ``role`` of each real point (value, Neumann, excluded) selects the stencil flavour (§1.5).
"""

from typing import NamedTuple

import numpy as np
import warp as wp

from . import copies, scratch, views
from .buffers import constant, stable_length
from .cloud import Cloud, PointKind
from .kernels import linalg as kl
from .kernels import lsmps as kls
from .kernels import lsmps3d as kls3
from .launches import launch
from .neighbors import NeighborList

__all__ = ["Role", "Roles", "TypeAStencil", "TypeBStencil", "derivative_names", "flavour_roles"]


class Role:
    """Role of a source point in a least-squares fit (METHOD.md §1.4, §1.5)."""

    VALUE = 0  #: carries a value phi_j (ordinary or Dirichlet point)
    NEUMANN = 1  #: carries normal-derivative data g_b = n_b . grad phi
    EXCLUDED = 2  #: not part of the fit


class Roles(NamedTuple):
    """The roles of a cloud's real points whose first ``prefix`` carry :attr:`Role.VALUE` (the
    solver's particles) and the rest ``tail``: a stencil flavour's roles without an array over
    every point (issue #6: the W-B step builds eight flavours of 46 000 points)."""

    prefix: int  #: the leading real points, all Role.VALUE
    tail: np.ndarray  #: int32 roles of the real points prefix, prefix + 1, ...

    def full(self) -> np.ndarray:
        """The roles of every real point as one int32 array."""
        return np.concatenate([np.zeros(self.prefix, dtype=np.int32), np.asarray(self.tail, dtype=np.int32)])


def flavour_roles(kind: np.ndarray, flavour: str) -> np.ndarray:
    """Roles of the real points for one stencil flavour (METHOD.md §1.5).

    * ``"vel"``: every point carries a value (wall nodes: Dirichlet velocity);
    * ``"pres"``: wall nodes carry Neumann data g_w, surface nodes their Dirichlet P_s;
    * ``"free"``: wall nodes excluded (hyperbolic fields such as the stress; shifting).
    """
    kind = np.asarray(kind)
    role = np.full(kind.shape, Role.VALUE, dtype=np.int32)
    if flavour == "pres":
        role[kind == PointKind.WALL] = Role.NEUMANN
    elif flavour == "free":
        role[kind == PointKind.WALL] = Role.EXCLUDED
    elif flavour != "vel":
        raise ValueError(f"flavour must be 'vel', 'pres' or 'free'; got {flavour!r}")
    return role


_A = {2: (kls.vec5, kls.assemble_type_a_2d, kls.apply_type_a_2d), 3: (kls3.vec9, kls3.assemble_type_a_3d, kls3.apply_type_a_3d)}
_A_MANY = {2: kls.apply_many_type_a_2d, 3: kls3.apply_many_type_a_3d}
_A_ROWS = {2: (kls.inherit_rows_2d, kls.coefficients_into_2d), 3: (kls3.inherit_rows_3d, kls3.coefficients_into_3d)}
_B = {2: (kls.vec6, kls.assemble_type_b_2d, kls.apply_type_b_2d), 3: (kls3.vec10, kls3.assemble_type_b_3d, kls3.apply_type_b_3d)}


def derivative_names(dim: int) -> tuple[str, ...]:
    """Names of the components of the derivative vector D (METHOD.md §1.1)."""
    if dim == 2:
        return ("x", "y", "xx", "xy", "yy")
    return ("x", "y", "z", "xx", "xy", "xz", "yy", "yz", "zz")


def _cloud_role_tail(cloud: Cloud, role, value_prefix: int) -> tuple[int, np.ndarray]:
    """(k0, the roles of the cloud's points k0, k0 + 1, ... up to its ghosts' end): the first k0
    real points carry Role.VALUE and are not listed; ghosts take their source's role. ``role``: a
    :class:`Roles` (k0 its prefix), the roles of every real point (k0 = ``value_prefix``, the
    caller's promise) or None (every point a value)."""
    n, n_total = cloud.n_real, cloud.n_total
    if role is None:
        return n_total, np.zeros(0, dtype=np.int32)
    if isinstance(role, Roles):
        k0, tail = int(role.prefix), np.asarray(role.tail, dtype=np.int32)
        if k0 < 0 or k0 + len(tail) != n:
            raise ValueError(f"role: a prefix of {k0} and {len(tail)} listed roles for a cloud of {n} real points")
    else:
        r = np.asarray(role, dtype=np.int32)
        k0 = int(min(max(value_prefix, 0), n))
        tail = r[k0:n]
    if cloud.n_ghosts == 0:  # source is the identity
        return k0, tail.copy()
    src = cloud.source_host[n:] if cloud.source_host is not None else cloud.source.numpy()[n:]
    ghosts = np.zeros(len(src), dtype=np.int32)
    listed = src >= k0
    ghosts[listed] = tail[src[listed] - k0]
    return k0, np.concatenate([tail, ghosts])


def _device_roles(tail: np.ndarray, k0: int, n_total: int, device, buffers=None) -> wp.array:
    """The roles of the cloud's n_total points on the device: the first k0 are Role.VALUE (== 0)
    and are set there, only the ``tail`` after them is uploaded. With ``buffers`` (a stencil's
    kept arrays) in the array kept there, written only where the roles differ from the ones it
    holds (the same flavour's roles, step after step: no copy)."""
    if buffers is not None and k0:
        def fill(out):
            copies.zero(views.prefix(out, k0))
            if len(tail):
                copies.put(out, tail, k0)

        return buffers.kept("role", n_total, wp.int32, np.concatenate([[k0, n_total], tail]), fill)
    if not k0:
        return scratch.upload(tail, wp.int32, device)
    out = scratch.zeros(n_total, wp.int32, device)
    if len(tail):
        copies.put(out, tail, k0)  # one copy from the host, no device temporary
    return out


def fallback_counts(flags: np.ndarray) -> dict[str, int]:
    """How often each fallback of METHOD.md §1.6 fired."""
    return {
        "regularised": int(np.count_nonzero(flags & kl.FLAG_REGULARISED)),
        "linear": int(np.count_nonzero(flags & kl.FLAG_LINEAR)),
        "isolated": int(np.count_nonzero(flags & kl.FLAG_ISOLATED)),
    }


def fallback_dict(counts) -> dict[str, int]:
    """The three fallback counts of :meth:`_Stencil.fallback_counts` (bits 0, 1, 2) by name."""
    return {"regularised": int(counts[0]), "linear": int(counts[1]), "isolated": int(counts[2])}


class _Stencil:
    device: wp.Device
    _k0: int  #: the cloud's leading points, all Role.VALUE
    _role_tail: np.ndarray  #: the roles of the cloud's points from _k0 on (ghosts included)

    def roles_at(self, idx: np.ndarray) -> np.ndarray:
        """The roles of the cloud's points ``idx`` (host indices)."""
        idx = np.asarray(idx)
        out = np.zeros(idx.shape, dtype=np.int32)
        listed = idx >= self._k0
        out[listed] = self._role_tail[idx[listed] - self._k0]
        return out

    def _field(self, f) -> wp.array:
        if isinstance(f, wp.array):
            return f
        return wp.array(np.ascontiguousarray(f, dtype=np.float64), dtype=wp.float64, device=self.device)

    @property
    def flags(self) -> np.ndarray:
        """Fallback flag bits per evaluation point (``FLAG_*`` of ``kernels/linalg.py``)."""
        return self._flags.numpy()

    @property
    def rows(self) -> np.ndarray:
        """Number of least-squares rows (value plus Neumann neighbours) per evaluation point."""
        return self._rows.numpy()

    def fallback_counts(self, out: wp.array | None = None) -> dict[str, int] | None:
        """:func:`fallback_counts` of the flags, counted on the device (three integers to the host).
        ``out``: a zeroed three-element int32 device array that takes the counts instead (no copy
        to the host; None returned): the caller reads them with its other counts
        (:func:`fallback_dict` makes the dict)."""
        n = self._flags.shape[0]
        counts = wp.zeros(3, dtype=wp.int32, device=self.device) if out is None else out
        if n:
            launch(kls.count_flag_bits, n, inputs=[self._flags], outputs=[counts], device=self.device)
        return fallback_dict(counts.numpy()) if out is None else None


class TypeAStencil(_Stencil):
    """Type-A LSMPS coefficients alpha_ij at the leading real points of ``cloud`` (METHOD.md §1.2).

    Args:
        cloud: the point cloud (positions frozen for the stencil's lifetime).
        neighbors: CSR lists of the first ``neighbors.n_queries`` real points into the cloud, self
            excluded; those points are the stencil's evaluation points.
        re: influence radius [m]. rs: LS scale r_s [m].
        role: :class:`Role` per real point, or a :class:`Roles` (its prefix takes the place of
            ``value_prefix``); default: all values.
        base: optional stencil, or sequence of stencils, on the same cloud and neighbour lists
            with the same ``re`` and ``rs``: the coefficients of every evaluation point none of
            whose neighbours has a role differing from the base's are the base's (read where
            they lie: :attr:`coefficients`), and only the other rows are assembled, into this
            stencil's own array (from the base whose roles differ at the fewest points). A row
            depends only on its neighbours' positions, normals and roles, so the result is
            identical to a fresh build, fallback flags included. Where no row differs, the
            stencil shares the base's coefficient arrays (no stencil writes its coefficients
            after construction).
        buffers: optional :class:`~warp_lsmps.buffers.BufferScope` whose arrays (kept from an
            earlier time step) take the coefficients, flags and row counts instead of fresh
            allocations (issue #6); they are this stencil's until the scope is handed out again.
        value_prefix: the caller's promise that the first ``value_prefix`` real points have
            ``Role.VALUE`` (the solver's particles): only the others are scanned for special roles
            and uploaded (issue #6: no pass over every point per stencil).
    """

    def __init__(self, cloud: Cloud, neighbors: NeighborList, *, re: float, rs: float, role=None, base=None, buffers=None, value_prefix: int = 0):
        self.device = cloud.x.device
        self.cloud, self.neighbors = cloud, neighbors
        self.re, self.rs = float(re), float(rs)
        vec_t, assemble, self._apply = _A[cloud.dim]
        n = neighbors.n_queries
        if n > cloud.n_real:
            raise ValueError(f"neighbour lists cover {n} points but the cloud has {cloud.n_real} real points")
        self.n_eval = n
        self.vec_type = vec_t  #: Warp vector type of one coefficient / derivative vector
        self._k0, self._role_tail = k0, tail = _cloud_role_tail(cloud, role, value_prefix)
        #: the few points that are not plain values
        self._special = k0 + np.flatnonzero(tail != Role.VALUE)
        self.role = _device_roles(tail, k0, cloud.n_total, self.device, buffers)
        self._assembled = n  # evaluation points assembled, or the device mask of them (rows_assembled)
        none = constant((), wp.int32, self.device)  # the kernels' "no mask": one empty array per device
        self._whole = None  # the coefficients as one array, made when asked for (alpha)
        self._shares = None  # the stencil whose coefficient arrays this one shares (no row differs)
        mask = None
        if base is not None:
            mask, src = self._rows_to_assemble(base, buffers)
        if mask is None:
            self._alpha, self._flags, self._rows = self._arrays(buffers, neighbors.nnz, n, vec_t)
            self.own, self.own_rows = constant((), vec_t, self.device), none
            mask, launch_n, target = none, n, self._alpha
        elif mask.shape[0] == 0:  # the same roles where they matter: the base's arrays (read-only, as every stencil's)
            self._alpha, self.own, self.own_rows, self._flags, self._rows = src._alpha, src.own, src.own_rows, src._flags, src._rows
            self._shares = src._shares or src
            self._assembled = launch_n = 0
        else:
            # the rows that see a differing role, found on the device: assembled into this stencil's
            # own array; every other row reads the base's coefficients where they lie (the base's
            # shared array, or its own rows, copied: inherit_rows), with no copy of the whole array
            self._alpha = src._alpha
            self.own, self._flags, self._rows = self._arrays(buffers, neighbors.nnz, n, vec_t)
            self.own_rows = buffers.get("own_rows", n, wp.int32) if buffers is not None else scratch.empty(n, wp.int32, self.device)
            launch(_A_ROWS[cloud.dim][0], n, inputs=[neighbors.offsets, mask, src.own, src.own_rows, src._flags, src._rows], outputs=[self.own, self.own_rows, self._flags, self._rows], device=self.device)
            self._assembled, launch_n, target = mask, n, self.own
        if launch_n:
            launch(
                assemble,
                launch_n,
                inputs=[cloud.x, neighbors.offsets, neighbors.indices, self.role, cloud.normal, wp.float64(re), wp.float64(rs), none, mask],
                outputs=[target, self._flags, self._rows],
                device=self.device,
            )

    @property
    def coefficients(self) -> tuple:
        """``(alpha, own, own_rows)``, the coefficient arguments of the kernels that read a type-A
        stencil (``kernels/lsmps.py`` ``owns_row``): row i's coefficients lie in ``own`` where
        ``own_rows[i] != 0``, else in ``alpha`` (a base's array, shared). A stencil built without
        a base has all its rows in ``alpha`` (``own`` and ``own_rows`` empty)."""
        return self._alpha, self.own, self.own_rows

    @property
    def alpha(self) -> wp.array:
        """Every neighbour pair's coefficient vector as one array (aligned with the neighbour
        lists; its length is the kept array's, >= nnz). A stencil built on a base gathers them
        from its own rows and the base's the first time this is asked (one launch); the solver's
        kernels read :attr:`coefficients` instead."""
        if self._shares is not None:
            return self._shares.alpha
        if self.own_rows.shape[0] == 0:
            return self._alpha
        if self._whole is None:
            self._whole = wp.empty(self._alpha.shape[0], dtype=self.vec_type, device=self.device)
            if self.n_eval:
                launch(_A_ROWS[self.cloud.dim][1], self.n_eval, inputs=[self.neighbors.offsets, *self.coefficients], outputs=[self._whole], device=self.device)
        return self._whole

    @property
    def rows_assembled(self) -> int:
        """Evaluation points whose moment matrices this stencil assembled (the others are its
        base's); counted from the device mask when asked."""
        a = self._assembled
        return a if isinstance(a, int) else int(np.count_nonzero(a.numpy()))

    def _arrays(self, buffers, nnz: int, n: int, vec_t):
        """Coefficients (one vector per neighbour pair), flags and row counts: fresh, or views
        of the scope's kept arrays."""
        size = stable_length(nnz)  # (>= nnz: the kernels read the pairs through the lists' offsets)
        if buffers is None:
            return (wp.empty(size, dtype=vec_t, device=self.device), wp.empty(n, dtype=wp.int32, device=self.device), wp.empty(n, dtype=wp.int32, device=self.device))
        return buffers.get("alpha", size, vec_t), buffers.get("flags", n, wp.int32), buffers.get("rows", n, wp.int32)

    def _rows_to_assemble(self, base, buffers=None):
        """The evaluation points that see a role differing from the base's, as a device mask over
        them (empty: none differ), and that base (of several, the one whose roles differ at the
        fewest points); ``(None, None)`` where no base fits (other cloud, neighbour lists, re or rs).
        With ``buffers`` the marks of the differing points are kept there, made again only where
        those points change (step after step they do not: no copy from the host)."""
        bases = [base] if isinstance(base, TypeAStencil) else list(base)
        fits = [b for b in bases if b.cloud is self.cloud and b.neighbors is self.neighbors and (b.re, b.rs) == (self.re, self.rs)]
        if not fits:
            return None, None
        differing = [self._differing(b) for b in fits]
        k = int(np.argmin([len(d) for d in differing]))
        b = fits[k]
        if len(differing[k]) == 0:
            return constant((), wp.int32, self.device), b
        nl = self.neighbors
        n_total, points = self.cloud.n_total, differing[k]

        def mark(differ):
            copies.zero(differ)
            launch(kls.mark_indices, len(points), inputs=[scratch.upload(points, wp.int32, self.device)], outputs=[differ], device=self.device)

        if buffers is not None:
            differ = buffers.kept("differ", n_total, wp.int32, np.concatenate([[n_total], points]), mark)
        else:
            differ = scratch.empty(n_total, wp.int32, self.device)
            mark(differ)
        seen = scratch.empty(self.n_eval, wp.int32, self.device)
        if self.n_eval:
            launch(kls.rows_seeing, self.n_eval, inputs=[nl.offsets, nl.indices, differ], outputs=[seen], device=self.device)
        return seen, b

    def _differing(self, base: "TypeAStencil") -> np.ndarray:
        """The points whose role differs from the base's: only points that are not plain values
        in one of the two can (a comparison of the few, not of every point)."""
        if self._k0 == base._k0:  # both promise values before k0: compare the rest directly
            return self._k0 + np.flatnonzero(self._role_tail != base._role_tail)
        idx = np.union1d(self._special, base._special)
        return idx[self.roles_at(idx) != base.roles_at(idx)]

    def apply(self, f, g=None, *, parity: float = 1.0, out: wp.array | None = None) -> wp.array:
        """[D phi] at every evaluation point: ``wp.array`` of vectors of width 5 (2D) or 9 (3D).

        Args:
            f: values at the real points (``(n_real,)`` numpy or ``wp.array[float64]``).
            g: normal-derivative data at the Neumann points (ignored elsewhere).
            parity: +1 (even) or -1 (odd) value of the field on mirror ghosts (METHOD.md §2.4).
        """
        n = self.n_eval
        fw = self._field(f)
        gw = fw if g is None else self._field(g)
        if out is None:
            out = scratch.empty(n, self.vec_type, self.device)
        nl = self.neighbors
        launch(
            self._apply,
            n,
            inputs=[nl.offsets, nl.indices, self.role, self.cloud.source, self.cloud.n_real, wp.float64(parity), *self.coefficients, fw, gw],
            outputs=[out],
            device=self.device,
        )
        return out


    def apply_many(self, fields, gs=None, *, parities=None, stacked: bool = False) -> list:
        """:meth:`apply` of several fields on this stencil in one launch (``apply_many`` of
        ``kernels/lsmps.py``, bit-identical to separate :meth:`apply` calls): the coefficients
        are read once for all fields, which is what one apply costs (memory-bound).

        Args:
            fields: m fields, each as :meth:`apply`'s ``f`` (values at the real points), or one
                ``(m, n_real)`` float64 ``wp.array`` of them (taken as it is, no copies).
            gs: m Neumann data (None entries, or None for all: the field itself, as in :meth:`apply`),
                or one ``(m, n_real)`` ``wp.array`` of them.
            parities: m mirror parities (default all +1).
            stacked: return the ``(m, n_eval)`` array itself instead of its rows.
        Returns:
            m ``wp.array`` of derivative vectors (rows of one ``(m, n_eval)`` array).
        """
        n_pts = self.cloud.n_real
        two_d = lambda a: isinstance(a, wp.array) and a.ndim == 2  # noqa: E731
        m = fields.shape[0] if two_d(fields) else len(fields)
        if m == 0:
            return []
        if gs is None or two_d(gs):
            gs_list = [None] * m if gs is None else None
        else:
            gs_list = list(gs)
        parities = [1.0] * m if parities is None else [float(p) for p in parities]
        if (gs_list is not None and len(gs_list) != m) or (two_d(gs) and gs.shape[0] != m) or len(parities) != m:
            raise ValueError(f"apply_many: {m} fields but {len(gs_list) if gs_list is not None else gs.shape[0]} Neumann data and {len(parities)} parities")
        for name, a in (("fields", fields), ("gs", gs)):
            if two_d(a) and (a.shape[1] != n_pts or a.dtype != wp.float64 or a.device != self.device):
                raise ValueError(f"apply_many: {name} of shape {a.shape} ({a.dtype}, {a.device}); ({m}, {n_pts}) float64 on {self.device} expected")
        if two_d(fields):
            F = fields
        else:
            F = wp.empty((m, n_pts), dtype=wp.float64, device=self.device)
            for c in range(m):
                fw = self._field(fields[c])
                if fw.shape[0] != n_pts:
                    raise ValueError(f"apply_many: field {c} has {fw.shape[0]} values; the cloud has {n_pts} real points")
                copies.copy(F[c], fw)
        if two_d(gs):
            G = gs
        elif all(g is None for g in gs_list):
            G = F  # no data: as apply, g = f
        else:
            G = wp.empty((m, n_pts), dtype=wp.float64, device=self.device)
            for c in range(m):
                copies.copy(G[c], F[c] if gs_list[c] is None else self._field(gs_list[c]))
        out = scratch.empty((m, self.n_eval), self.vec_type, self.device)
        nl = self.neighbors
        launch(
            _A_MANY[self.cloud.dim],
            self.n_eval,
            inputs=[nl.offsets, nl.indices, self.role, self.cloud.source, self.cloud.n_real, constant(parities, wp.float64, self.device), *self.coefficients, F, G],
            outputs=[out],
            device=self.device,
        )
        return out if stacked else [out[c] for c in range(m)]

class TypeBStencil(_Stencil):
    """Type-B LSMPS coefficients at query points: value and derivatives (METHOD.md §1.3).

    Args:
        cloud: the source cloud. queries: ``wp.array[wp.vec3d]`` query positions [m].
        neighbors: CSR lists of the queries into the cloud (a coincident point included).
        re, rs: influence radius and LS scale [m]. role: :class:`Role` per real point, or a
            :class:`Roles`.
        order: 2 (p = 2 fit) or 1 (value and gradient only; second derivatives returned as 0).
        value_prefix: as :class:`TypeAStencil`'s (the first points' roles are not uploaded).
        buffers: optional kept arrays (a :class:`~warp_lsmps.buffers.BufferScope`) for the roles,
            written only where they change from one build to the next.
    """

    def __init__(self, cloud: Cloud, queries: wp.array, neighbors: NeighborList, *, re: float, rs: float, role=None, order: int = 2, value_prefix: int = 0, buffers=None):
        if order not in (1, 2):
            raise ValueError(f"order must be 1 (value and gradient) or 2 (p = 2); got {order!r}")
        self.device = cloud.x.device
        self.cloud, self.queries, self.neighbors = cloud, queries, neighbors
        vec_t, assemble, self._apply = _B[cloud.dim]
        nq = queries.shape[0]
        self._k0, self._role_tail = k0, tail = _cloud_role_tail(cloud, role, value_prefix)
        self.role = _device_roles(tail, k0, cloud.n_total, self.device, buffers)
        self.alpha = scratch.empty(stable_length(neighbors.nnz), vec_t, self.device)  # the step's (a fit lives for its step); length >= nnz
        self._flags = scratch.empty(nq, wp.int32, self.device)
        self._rows = scratch.empty(nq, wp.int32, self.device)
        self.vec_type = vec_t  #: Warp vector type of one coefficient / derivative vector
        launch(
            assemble,
            nq,
            inputs=[
                cloud.x, queries, neighbors.offsets, neighbors.indices, self.role, cloud.normal,
                wp.float64(re), wp.float64(rs), int(order),
            ],
            outputs=[self.alpha, self._flags, self._rows],
            device=self.device,
        )  # fmt: skip

    def apply(self, f, g=None, *, parity: float = 1.0) -> wp.array:
        """[phi, D phi] at every query point: vectors of width 6 (2D) or 10 (3D)."""
        nq = self.queries.shape[0]
        fw = self._field(f)
        gw = fw if g is None else self._field(g)
        out = scratch.empty(nq, self.vec_type, self.device)  # a temporary of the step in progress (warp_lsmps.scratch)
        nl = self.neighbors
        launch(
            self._apply,
            nq,
            inputs=[nl.offsets, nl.indices, self.role, self.cloud.source, self.cloud.n_real, wp.float64(parity), self.alpha, constant((), self.vec_type, self.device), constant((), wp.int32, self.device), fw, gw],
            outputs=[out],
            device=self.device,
        )
        return out
