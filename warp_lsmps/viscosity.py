"""Implicit (backward-Euler) solvent viscosity (METHOD.md §3.4).

The explicit viscous term bounds the step by dt <= 0.1 rho l0^2 / mu: 9.6e-5 s for the rod-climbing
fluid of case W-A (mu_s = 1.63 Pa s, l0 = 1.25 mm) and 3.9e-6 s for W-B (mu_s = 10 Pa s,
l0 = 0.625 mm). Treated implicitly, each velocity component solves

    (1 - dt nu L_h) u*_c = u^E_c,        nu = mu / rho,

where u^E is the predictor without its viscous term (seed eq. 6, or the Heun stages of §3.4) and
L_h the same LSMPS viscous operator the explicit predictor applies (``Simulation._acceleration``):

* planar, and u_z in axisymmetric geometry: the scalar Laplacian (axisymmetric f_rr + f_r / r + f_zz);
* u_r and u_theta: the vector Laplacian nabla^2 u - u / r^2 (METHOD.md §2.1), and within r_e of the
  axis its regularised form r (phi_rr + 3 phi_r / r + phi_zz) of phi = u / r (§2.4).

The rows come from the ``visc`` type-A stencils (walls carrying their Dirichlet velocity, free-slip
components their zero Neumann data, §5.3). Surface nodes carry the type-B fit of the particles'
velocity (§4.4), which is linear in the unknowns: u_s = sum_j beta_sj u_j. It is eliminated into
the matrix (A_ff + A_fs B), so the surface coupling is implicit too; lagging it would leave the
step bounded by an explicit boundary term.

Assembly (issue #6): the bulk of each row has the stencil's own pattern, and one kernel
(``kernels/integrate.py``: ``assemble_viscous_rows``) writes the rows of (1 - nu dt L_h) straight
into a padded CSR matrix on the device, from the stencil's coefficients in place, with the wall
terms K u_known in the right-hand side; :class:`warp_lsmps.padded.PaddedRows` sorts and coalesces the
rows (Warp's ``bsr_compress`` algorithm, in the project's kernels). The surface
nodes' elimination (A_fs B, the regularised rows' reduced fit, the tangential-stress coupling, the
swirl's stress-free data) touches only the few hundred rows whose stencil sees a surface node:
``count_surface_coupling`` and ``fill_surface_coupling`` find those slots in the stencil's rows and
write their entries on the device, from the fit's rows at the surface nodes (:class:`FitRows`)
and per-node coefficient tables (:class:`SurfaceCoupling`: which combination of the fit's value
and gradient weights each kind of surface datum is), as extra entries of those rows
(:func:`viscous_system` with a :class:`DeviceSurface`). The same entries built on the host from
SciPy products over the slots (:class:`SurfaceSlots` gathered on the device, :class:`SurfaceRows`,
:meth:`ViscousRows.eliminated`, ``Simulation._coupled_rows``) and :func:`viscous_operator`, the
host assembly of the operator over all rows, are the references of the tests. The solve goes through
:func:`warp_lsmps.linear_solvers.solve` (SciPy BiCGSTAB on the CPU, Warp BiCGSTAB on CUDA), Jacobi
preconditioned, warm-started (from u^E, or from u^E plus the previous step's correction: the
solver's ``x0``), relative tolerance VISCOUS_TOL (1e-8). The matrix is an M-matrix-like
shift of the viscous Laplacian, diagonally dominant for dt nu / l0^2 of order 1, so a few tens of
iterations suffice.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import warp as wp
import warp.sparse as wps

from . import copies, scratch
from .kernels import integrate as ki
from .launches import launch
from .linear_solvers import PendingSolve, SolveReport, solve
from .multigrid import AMG_MIN_UNKNOWNS, AggregationAMG, LaggedHierarchy
from .padded import PaddedRows
from .stencil import Role, TypeAStencil
from .sums import prefix_sum
from .validation import PRECONDITIONERS

__all__ = [
    "viscous_operator", "ViscousOperator", "implicit_viscous_solve", "coupled_viscous_solve", "VISCOUS_TOL",
    "SurfaceRows", "SurfaceSlots", "ViscousRows", "viscous_rows", "viscous_system", "solve_viscous_rows",
    "FitRows", "SurfaceCoupling", "DeviceSurface",
]  # fmt: skip

_MODES = {"planar": ki.VISCOUS_PLANAR, "scalar": ki.VISCOUS_SCALAR, "vector": ki.VISCOUS_VECTOR}

#: relative residual of the implicit viscous solves, the PPE's (1e-8): 1e-10 until the eleventh
#: session; on W-B coarse (Omega = 4, 40 steps on the CPU) 48.2 -> 37.2 iterations a step, and the
#: rod height moved 2e-8 relative, five orders below the discretisation error (docs/performance.md)
VISCOUS_TOL = 1e-8
VISCOUS_AMG_MIN_DIFFUSION = 100.0  #: ... and from this nu dt / l0^2 on (W-B coarse, 11.5k particles, CPU: at 12.8 Jacobi 41 ms against 68, at 128 101 ms against 83)


@dataclass
class ViscousOperator:
    """L_h u = A u_f + K u_known + N g + N_phi g_phi at the particles, as sparse matrices.

    Attributes:
        A: ``(nf, nf)`` coefficients on the particle values (surface-node fits eliminated).
        K: ``(nf, n_real)`` coefficients on the known values (Dirichlet walls; zero columns elsewhere).
        N: ``(nf, n_real)`` coefficients on the Neumann data g = n . grad u of the Neumann points
            (ordinary rows).
        N_phi: ``(nf, n_real)`` coefficients on the Neumann data of phi = u / r (the regularised
            near-axis rows of mode "vector"; zero otherwise).
    """

    A: sp.csr_matrix
    K: sp.csr_matrix
    N: sp.csr_matrix
    N_phi: sp.csr_matrix


def viscous_operator(stencil: TypeAStencil, nf: int, ns: int, *, fit_matrix: sp.csr_matrix | None, mode: str, parity: float, re: float, reduced_fit: sp.csr_matrix | None = None) -> ViscousOperator:
    """Assemble the LSMPS viscous operator of one velocity component (METHOD.md §2.1, §2.4).

    Args:
        stencil: the component's ``visc`` type-A stencil (evaluation points: the nf particles).
        nf, ns: particles (points 0..nf-1) and surface nodes (nf..nf+ns-1); the rest are walls.
        fit_matrix: ``(ns, nf)`` value weights of the surface nodes' type-B fit (with the
            component's parity folded in), or None without surface nodes.
        mode: ``"planar"`` (d_xx + d_yy), ``"scalar"`` (axisymmetric f_rr + f_r / r + f_zz) or
            ``"vector"`` (axisymmetric nabla^2 u - u / r^2, regularised within ``re`` of the axis).
        parity: the component's axis parity (ghost value = parity * source value).
        re: r_e [m]: the radius of the regularised near-axis rows.
        reduced_fit: ``(ns, nf)`` weights giving the surface nodes' phi = u / r (mode "vector":
            the fit of the particles' u / r, as the explicit predictor takes it).
    """
    if mode not in ("planar", "scalar", "vector"):
        raise ValueError(f"mode must be 'planar', 'scalar' or 'vector'; got {mode!r}")
    cloud, nl = stencil.cloud, stencil.neighbors
    n_real = cloud.n_real
    offsets = nl.offsets.numpy()
    idx = nl.indices.numpy()[: offsets[nf]]
    alpha = stencil.alpha.numpy()[: offsets[nf]]
    role = stencil.role.numpy()[idx]
    src = cloud.source.numpy()[idx]
    x = cloud.x.numpy()
    row = np.repeat(np.arange(nf), np.diff(offsets[: nf + 1]))
    r_i = x[row, 0]
    par = np.where(idx >= n_real, parity, 1.0)
    value = role == Role.VALUE
    w = alpha[:, 2] + alpha[:, 4]
    if mode != "planar":
        w = w + alpha[:, 0] / r_i
    reg = np.zeros(len(row), dtype=bool)
    w_reg = np.zeros(len(row))
    if mode == "vector":
        reg = r_i < re
        # r_i (phi_rr + 3 phi_r / r_i + phi_zz) with phi_j = u_j / r_j (even: a ghost carries phi of its source)
        w_reg = r_i * (alpha[:, 2] + 3.0 * alpha[:, 0] / r_i + alpha[:, 4])
    surface_src = (src >= nf) & (src < nf + ns)
    cols, vals, rows = [], [], []
    # ordinary rows: sum_j w_ij (par u_src - u_i)
    ok = value & ~reg
    rows += [row[ok], row[ok]]
    cols += [src[ok], row[ok]]
    vals += [w[ok] * par[ok], -w[ok]]
    # regularised rows: sum_j w_reg_ij (phi_src - u_i / r_i), phi_src = u_src / r_src; a surface
    # node's phi is the reduced fit (Sreg below), not its u over its r (an axis node has r = 0)
    ok = value & reg
    nbr = ok & ~surface_src
    r_src = x[src[nbr], 0]
    rows += [row[nbr], row[ok]]
    cols += [src[nbr], row[ok]]
    vals += [w_reg[nbr] * np.divide(1.0, r_src, out=np.zeros(len(r_src)), where=r_src > 0), -w_reg[ok] / r_i[ok]]
    if mode == "vector":
        plain = np.flatnonzero(x[:nf, 0] >= re)
        rows.append(plain)
        cols.append(plain)
        vals.append(-1.0 / x[plain, 0] ** 2)
    full = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nf, n_real))
    neu = role == Role.NEUMANN
    ok = neu & ~reg
    N = sp.csr_matrix((w[ok] * par[ok], (row[ok], src[ok])), shape=(nf, n_real))
    ok = neu & reg
    N_phi = sp.csr_matrix((w_reg[ok], (row[ok], src[ok])), shape=(nf, n_real))
    A = full[:, :nf].tocsr()
    known = np.ones(n_real)
    known[: nf + ns] = 0.0  # particles and surface nodes are not known data
    K = (full @ sp.diags(known)).tocsr()
    K.eliminate_zeros()
    if ns and fit_matrix is not None:
        A = A + full[:, nf : nf + ns] @ fit_matrix
        m = value & reg & surface_src
        if np.any(m):
            Sreg = sp.csr_matrix((w_reg[m], (row[m], src[m] - nf)), shape=(nf, ns))
            A = A + Sreg @ reduced_fit
    return ViscousOperator(A=sp.csr_matrix(A), K=K, N=N, N_phi=N_phi)


def implicit_viscous_solve(op: ViscousOperator, u_explicit: np.ndarray, known: np.ndarray, *, nu_dt: float, device, backend: str = "auto", A=None, extra=None, atol: float = 0.0) -> tuple[np.ndarray, SolveReport]:
    """u* with (1 - nu dt L_h) u* = u^E (METHOD.md §3.4).

    Args:
        op: the component's :class:`ViscousOperator`.
        u_explicit: u^E at the particles [m/s]; also the initial guess.
        known: the component's values at every real point (walls: u_w^{k+1}) [m/s].
        nu_dt: nu dt [m^2] (> 0).
        A: the operator on the particle values to use instead of ``op.A`` (e.g. with Neumann data
            that depend on the unknowns folded in); ``extra``: a constant part of L_h u [m/s / m^2].
        atol: absolute floor on the residual [m/s] (:func:`warp_lsmps.linear_solvers.solve`): a
            right-hand side at round-off (a fluid at rest, |u^E| ~ 1e-17 m/s) cannot meet
            VISCOUS_TOL relative to itself.
    Returns:
        u* at the particles and the solve report.
    """
    nf = op.A.shape[0]
    M = (sp.identity(nf, format="csr") - nu_dt * (op.A if A is None else A)).tocsr()
    M.sort_indices()
    rhs = u_explicit + nu_dt * (op.K @ known + (0.0 if extra is None else extra))
    matrix = wps.bsr_from_triplets(nf, nf, *_triplets(M, device), prune_numerical_zeros=False)
    b = wp.array(rhs, dtype=wp.float64, device=device)
    x = wp.array(np.ascontiguousarray(u_explicit, dtype=np.float64), dtype=wp.float64, device=device)
    report = solve(matrix, b, x, backend=backend, tol=VISCOUS_TOL, atol=atol)
    return x.numpy(), report


def coupled_viscous_solve(L: sp.csr_matrix, extra: np.ndarray, u_explicit: np.ndarray, *, nu_dt: float, device, backend: str = "auto", atol: float = 0.0) -> tuple[np.ndarray, SolveReport]:
    """u* with (1 - nu dt L) u* = u^E + nu dt extra for components solved together (METHOD.md §3.4, §4.3).

    The tangential stress balance at the free surface makes the Neumann data d_n u of each
    in-plane component depend on the tangential derivatives of both (``Simulation._tangential_matrices``),
    so their backward-Euler solves couple; ``L`` is the block operator on the stacked particle
    values [u_a; u_b] and ``extra`` its known part (walls, Neumann offsets) [m/s / m^2].

    Args:
        L: ``(m nf, m nf)`` operator on the stacked unknowns [1/m^2].
        extra: ``(m nf,)`` constant part of L_h u.
        u_explicit: ``(m nf,)`` u^E stacked [m/s]; also the initial guess.
        nu_dt: nu dt [m^2] (> 0); atol: absolute residual floor [m/s] (:func:`implicit_viscous_solve`).
    Returns:
        u* stacked and the solve report.
    """
    n = L.shape[0]
    M = (sp.identity(n, format="csr") - nu_dt * L).tocsr()
    M.sort_indices()
    matrix = wps.bsr_from_triplets(n, n, *_triplets(M, device), prune_numerical_zeros=False)
    b = wp.array(u_explicit + nu_dt * extra, dtype=wp.float64, device=device)
    x = wp.array(np.ascontiguousarray(u_explicit, dtype=np.float64), dtype=wp.float64, device=device)
    report = solve(matrix, b, x, backend=backend, tol=VISCOUS_TOL, atol=atol)
    return x.numpy(), report


def _triplets(M: sp.csr_matrix, device):
    coo = M.tocoo()
    return (
        wp.array(coo.row.astype(np.int32), dtype=wp.int32, device=device),
        wp.array(coo.col.astype(np.int32), dtype=wp.int32, device=device),
        wp.array(coo.data.astype(np.float64), dtype=wp.float64, device=device),
    )


# ------------------------------------------------------------------ device assembly (issue #6)


@dataclass
class SurfaceRows:
    """The rows of one component's L_h whose stencil sees a surface node, on the host: the part of
    the operator that the surface-node elimination changes (METHOD.md §3.4, §4.4). The matrices are
    ``(R, ns)``, row r for particle ``rows[r]``, the columns the surface nodes; they are the
    restrictions of :func:`viscous_operator`'s ``full[:, nf:nf+ns]``, its S_reg, ``N[:, surf]`` and
    ``N_phi[:, surf]`` to those rows.

    Attributes:
        rows: ``(R,)`` particles, ascending.
        value: w_ij par_j on the surface nodes' values (ordinary rows): A_fs.
        reduced: w_reg_ij on the surface nodes' phi = u / r (regularised rows): S_reg.
        N: w_ij par_j on the surface nodes' Neumann data g (ordinary rows).
        N_phi: w_reg_ij on the surface nodes' Neumann data of phi (regularised rows).
    """

    rows: np.ndarray
    value: sp.csr_matrix
    reduced: sp.csr_matrix
    N: sp.csr_matrix
    N_phi: sp.csr_matrix


@dataclass
class SurfaceSlots:
    """One component's surface slots on the device (``count_surface_slots``,
    ``fill_surface_slots``): the neighbour slots of the particles' ``visc`` stencil rows whose
    source is a surface node, grouped by row (``offsets``, CSR over the nf particles), each with
    its node (0 .. ns-1), kind (``SURFACE_SLOT_*``) and weight (w_ij times the ghost parity, or
    w_reg_ij) [1/m^2]."""

    offsets: wp.array
    node: wp.array
    kind: wp.array
    weight: wp.array
    total: int


@dataclass
class ViscousRows:
    """One velocity component's L_h for the device assembly (:func:`viscous_system`): its ``visc``
    stencil, read in place by the kernels, and the operator's mode and parity. Its surface slots
    (:class:`SurfaceSlots`, gathered on the device) and their host matrices
    (:class:`SurfaceRows`) are made when first asked for: the device assembly of the surface
    entries reads the stencil directly."""

    stencil: TypeAStencil
    nf: int
    ns: int
    mode: str
    parity: float
    re: float
    _slots: SurfaceSlots | None = None
    _surface: SurfaceRows | None = None

    @property
    def slots(self) -> SurfaceSlots:
        """The surface slots on the device (one integer to the host, their count; then kept)."""
        if self._slots is None:
            self._slots = _surface_slots(self.stencil, self.nf, self.ns, self.mode, self.parity, self.re)
        return self._slots

    @property
    def surface(self) -> SurfaceRows:
        """The slots as host matrices (one copy to the host, then kept)."""
        if self._surface is None:
            self._surface = _host_surface_rows(self.slots, self.ns)
        return self._surface

    def eliminated(self, fit_matrix: sp.csr_matrix | None, reduced_fit: sp.csr_matrix | None = None) -> sp.csr_matrix:
        """``(R, nf)`` A_fs B + S_reg B_phi on the surface rows: the surface nodes' fits eliminated
        (the rows of :func:`viscous_operator`'s A that differ from the stencil's own pattern).
        ``fit_matrix``, ``reduced_fit``: as for :func:`viscous_operator`."""
        sr = self.surface
        out = sp.csr_matrix((len(sr.rows), self.nf))
        if self.ns and fit_matrix is not None:
            out = out + sr.value @ fit_matrix
            if sr.reduced.nnz:
                out = out + sr.reduced @ reduced_fit
        return sp.csr_matrix(out)


@dataclass
class FitRows:
    """A type-B fit at the surface nodes as a CSR over the nodes on the device (issue #6): node
    q's value, d_a and d_b are sum_j weights_qj . (u_j, ...) over its particles j = ``columns``
    (the fit's value matrices of all three columns; ``ghost`` flags a mirror-ghost pair, whose
    weight takes the field's axis parity)."""

    offsets: wp.array  #: (ns + 1,) int32
    columns: wp.array  #: particle indices, int32
    ghost: wp.array  #: 1 for a mirror-ghost pair, int32
    weights: wp.array  #: (value, d_a, d_b) weights, vec3d
    _nnz: int | None = None  #: the pairs, where the builder knows them without a copy back

    @property
    def nnz(self) -> int:
        """Number of pairs (one integer copied back if the rows were built on the device)."""
        if self._nnz is None:
            self._nnz = int(self.offsets[self.offsets.shape[0] - 1 :].numpy()[0])
        return self._nnz


@dataclass
class SurfaceCoupling:
    """The surface entries of one block row of :func:`viscous_system`, for their assembly on the
    device (``fill_surface_coupling``): each surface slot of kind ``kind`` (``SURFACE_SLOT_*`` of
    ``kernels/integrate.py``, in that order: value, reduced value, Neumann datum of u, of phi;
    weight W, node s)
    couples the row to the particles of s's fit in column block k where ``blocks[kind, k]``, with
    the weights W coef[kind, k, s] . (w_value, w_d_a, w_d_b) (a ghost pair times
    parity[kind, k]; a reduced slot divides by the particle's r), and adds W rhs[kind, s] to the
    constant part. The host arrays of the tables; m is the number of components solved together.

    Attributes:
        blocks: ``(4, m)`` bool.
        coef: ``(4, m, ns, 3)`` [1] for the value kinds, [1/m] for the Neumann data.
        parity: ``(4, m)`` the column component's axis parity (1 for the reduced phi).
        rhs: ``(4, ns)`` constant part of the slot's datum [m/s / m] (Neumann kinds) or 0.
    """

    blocks: np.ndarray
    coef: np.ndarray
    parity: np.ndarray
    rhs: np.ndarray

    @classmethod
    def eliminated(cls, m: int, ns: int, c: int, parity: float) -> "SurfaceCoupling":
        """The surface values eliminated through the fit in block row c (column block c, the
        component's parity; the reduced phi through the even fit divided by r), no Neumann
        coupling: :meth:`ViscousRows.eliminated`."""
        out = cls(np.zeros((4, m), dtype=bool), np.zeros((4, m, ns, 3)), np.ones((4, m)), np.zeros((4, ns)))
        out.blocks[0, c] = out.blocks[1, c] = True
        out.coef[0, c, :, 0] = out.coef[1, c, :, 0] = 1.0
        out.parity[0, c] = parity
        return out


@dataclass
class DeviceSurface:
    """The surface entries of :func:`viscous_system` assembled on the device: the fit and one
    :class:`SurfaceCoupling` per block row."""

    fit: FitRows
    coupling: list


def viscous_rows(stencil: TypeAStencil, nf: int, ns: int, *, mode: str, parity: float, re: float) -> ViscousRows:
    """One component's L_h for :func:`viscous_system` (METHOD.md §2.1, §2.4, §3.4); its slots
    whose source is a surface node are gathered on the device when asked for
    (:attr:`ViscousRows.slots`: ``count_surface_slots``, a scan, ``fill_surface_slots``).
    Arguments as for :func:`viscous_operator`."""
    if mode not in _MODES:
        raise ValueError(f"mode must be 'planar', 'scalar' or 'vector'; got {mode!r}")
    return ViscousRows(stencil, nf, ns, mode, parity, re)


def _surface_slots(stencil: TypeAStencil, nf: int, ns: int, mode: str, parity: float, re: float) -> SurfaceSlots:
    dev = stencil.device
    slot_offsets = wp.zeros(nf + 1, dtype=wp.int32, device=dev)
    total = 0
    if ns and nf:
        cloud, nl = stencil.cloud, stencil.neighbors
        counts = wp.empty(nf, dtype=wp.int32, device=dev)
        launch(ki.count_surface_slots, nf, inputs=[nl.offsets, nl.indices, stencil.role, cloud.source, nf, ns], outputs=[counts], device=dev)
        prefix_sum(counts, slot_offsets[1:], inclusive=True)
        total = int(slot_offsets[nf:].numpy()[0])
    size = max(total, 1)
    ints = wp.empty(2 * size, dtype=wp.int32, device=dev)  # node, kind: one allocation
    weights = wp.empty(size, dtype=wp.float64, device=dev)
    if total:
        launch(
            ki.fill_surface_slots, nf,
            inputs=[nl.offsets, nl.indices, stencil.role, cloud.source, *stencil.coefficients, cloud.x, cloud.n_real, nf, ns, _MODES[mode], wp.float64(parity), wp.float64(re), slot_offsets],
            outputs=[ints[:size], ints[size:], weights], device=dev,
        )  # fmt: skip
    return SurfaceSlots(slot_offsets, ints[:size], ints[size:], weights, total)


def _host_surface_rows(slots: SurfaceSlots, ns: int) -> SurfaceRows:
    total = slots.total
    if total == 0:
        empty = sp.csr_matrix((0, ns))
        return SurfaceRows(np.zeros(0, dtype=np.int64), empty, empty, empty, empty)
    offsets = slots.offsets.numpy()
    row = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    node, kind, weight = slots.node.numpy()[:total], slots.kind.numpy()[:total], slots.weight.numpy()[:total]
    rows, at = np.unique(row, return_inverse=True)

    def part(k):
        m = kind == k
        return sp.csr_matrix((weight[m], (at[m], node[m])), shape=(len(rows), ns))

    return SurfaceRows(rows, part(ki.SURFACE_SLOT_VALUE), part(ki.SURFACE_SLOT_REDUCED), part(ki.SURFACE_SLOT_NEUMANN), part(ki.SURFACE_SLOT_NEUMANN_PHI))


def viscous_system(blocks: list, surface, surface_rhs: list | None, u_explicit: np.ndarray, known: list, *, nu_dt: float, device, storage: PaddedRows | None = None, sizes=None) -> tuple:
    """(1 - nu dt L) u* = u^E + nu dt (K u_known + extra) on the device for m components solved
    together (METHOD.md §3.4, §4.3): block row c is component c's :class:`ViscousRows`, whose stencil
    part ``assemble_viscous_rows`` writes straight into a padded CSR matrix; the surface entries
    join the rows they touch as extra entries, and :class:`warp_lsmps.padded.PaddedRows` sorts and
    coalesces every row (``bsr_compress``'s algorithm) into a compact matrix.

    Args:
        blocks: m :class:`ViscousRows` on the same neighbour lists (one per component).
        surface: the surface entries, either a :class:`DeviceSurface` (assembled on the device
            from the fit and the stencils' surface slots, ``fill_surface_coupling``; issue #6) or, on the
            host, an m x m grid: ``surface[c][k]`` the ``(R_c, nf)`` entries of L on component k's
            particle values in component c's surface rows (``blocks[c].surface.rows``), or None
            [1/m^2]; e.g. :meth:`ViscousRows.eliminated` on the diagonal, the tangential
            coupling N M off it.
        surface_rhs: with the host grid, m ``(R_c,)`` constant parts of L u in the surface rows,
            or None [m/s / m^2]; ignored with a :class:`DeviceSurface` (its tables carry them).
        u_explicit: ``(m nf,)`` u^E stacked [m/s].
        known: m arrays of the components' values at every real point (walls: u_w^{k+1}) [m/s].
        nu_dt: nu dt [m^2] (> 0).
        storage: this kind of system's :class:`warp_lsmps.padded.PaddedRows` on ``device``, kept
            across steps: its padded arrays and its matrix are refilled, their arrays kept where
            they fit (issue #6: no new matrix arrays every step); None: fresh ones.
        sizes: this kind of system's :class:`warp_lsmps.buffers.LaggedSizes` (a
            :class:`DeviceSurface` only): the surface entries sized from earlier steps, not
            waited for; the caller checks ``sizes.overflowed()`` once the matrix was used.
    Returns:
        (matrix: compact ``warp.sparse`` CSR, rows sorted and unique (``storage.matrix`` where given);
        right-hand side: ``wp.array``).
    """
    m = len(blocks)
    nf, ns = blocks[0].nf, blocks[0].ns
    n = m * nf
    arr = lambda a, t: wp.array(np.ascontiguousarray(a), dtype=t, device=device)  # noqa: E731
    field = lambda a: a if isinstance(a, wp.array) else arr(np.asarray(a, dtype=np.float64), wp.float64)  # noqa: E731  (device arrays as they are)
    if isinstance(surface, DeviceSurface):
        e_off, e_col, e_val, e_rhs, extra_nnz = _device_surface_entries(blocks, surface, device, sizes)
    else:
        extra = _surface_entries(blocks, surface, n)
        extra_rhs = np.zeros(n)
        for c, b in enumerate(blocks):
            if surface_rhs[c] is not None and len(b.surface.rows):
                extra_rhs[c * nf + b.surface.rows] += surface_rhs[c]
        e_off, e_col, e_val = arr(extra.indptr.astype(np.int32), wp.int32), arr(extra.indices.astype(np.int32), wp.int32), arr(extra.data.astype(np.float64), wp.float64)
        e_rhs, extra_nnz = arr(extra_rhs, wp.float64), extra.nnz
    ue = field(u_explicit)
    known_w = [field(k) for k in known]
    capacity = scratch.empty(n, wp.int32, device)  # the step's temporaries (warp_lsmps.scratch)
    for c, b in enumerate(blocks):
        launch(ki.viscous_row_capacity, nf, inputs=[b.stencil.neighbors.offsets, e_off, c * nf], outputs=[capacity], device=device)
    nnz_capacity = sum(b.stencil.neighbors.nnz + nf for b in blocks) + extra_nnz
    rows = storage if storage is not None else PaddedRows(device)
    row_start, row_counts, columns, values = rows.open(n, capacity, nnz_capacity)  # (kept arrays, with headroom)
    rhs = scratch.empty(n, wp.float64, device)
    for c, b in enumerate(blocks):
        st, cloud = b.stencil, b.stencil.cloud
        launch(
            ki.assemble_viscous_rows, nf,
            inputs=[st.neighbors.offsets, st.neighbors.indices, st.role, cloud.source, *st.coefficients, cloud.x, cloud.n_real, nf, ns, _MODES[b.mode], wp.float64(b.parity), wp.float64(b.re), wp.float64(nu_dt), c * nf,
                    known_w[c], ue, e_rhs, e_off, e_col, e_val, row_start],
            outputs=[row_counts, columns, values, rhs], device=device,
        )  # fmt: skip
    # sorted, coalesced and packed on the device; A.nnz is nnz_capacity, an upper bound: no wait here
    return rows.compress(), rhs


def _device_surface_entries(blocks: list, surface: DeviceSurface, device, sizes=None) -> tuple:
    """The surface entries of :func:`viscous_system` assembled on the device (issue #6), straight
    from the ``visc`` stencils (their surface slots found in the kernels, not gathered first):
    per block row, ``count_surface_coupling`` sizes each row's entries, one scan over the m nf
    rows gives their CSR offsets (one integer to the host, their number) and
    ``fill_surface_coupling`` writes them and the rows' constant parts. Returns (offsets,
    columns, values, constant part, nnz). With ``sizes`` (the system's
    :class:`warp_lsmps.buffers.LaggedSizes`) the arrays get the room of earlier steps' counts and
    the offsets are clamped to it, without the host wait; nnz is then that room (an upper
    bound), and ``sizes.overflowed()`` after the solve tells whether the entries were cut."""
    m = len(blocks)
    nf, ns = blocks[0].nf, blocks[0].ns
    n = m * nf
    fit = surface.fit
    parts, bases, at = [], [], 0
    for c, sc in enumerate(surface.coupling):
        if sc.blocks.shape != (4, m) or sc.coef.shape != (4, m, ns, 3):
            raise ValueError(f"surface coupling of block {c}: tables of shape (4, {m}) and (4, {m}, {ns}, 3) expected; got {sc.blocks.shape}, {sc.coef.shape}")
        if ns and nf:
            part = np.concatenate([sc.blocks.astype(np.float64).ravel(), sc.parity.ravel(), sc.rhs.ravel(), sc.coef.ravel()])
            parts.append(part), bases.append(at)
            at += len(part)
    offsets = scratch.zeros(n + 1, wp.int32, device)
    rhs = scratch.zeros(n, wp.float64, device)
    if not (ns and nf):  # no surface slots
        empty = wp.empty(1, dtype=wp.int32, device=device)
        return offsets, empty, wp.empty(1, dtype=wp.float64, device=device), rhs, 0
    table = scratch.upload(np.concatenate(parts), wp.float64, device)  # one upload for every block row
    counts = scratch.empty(n, wp.int32, device)  # every row written by its block's launch
    for c, b in enumerate(blocks):
        st, cloud = b.stencil, b.stencil.cloud
        nl = st.neighbors
        launch(
            ki.count_surface_coupling, nf,
            inputs=[nl.offsets, nl.indices, st.role, cloud.source, cloud.x, nf, ns, _MODES[b.mode], wp.float64(b.re), fit.offsets, table, bases[c], m, c * nf],
            outputs=[counts], device=device,
        )  # fmt: skip
    prefix_sum(counts, offsets[1:], inclusive=True)
    if sizes is not None and not sizes.exact(sizes.SURFACE):  # arrays sized from earlier steps: no wait for the count
        nnz = sizes.room[sizes.SURFACE]
        sizes.clamp(offsets, n, sizes.SURFACE, nnz)
    else:
        nnz = int(copies.download(offsets, n, 1)[0])
        if sizes is not None:
            sizes.counted(sizes.SURFACE, nnz)
    columns = scratch.empty(max(nnz, 1), wp.int32, device)
    values = scratch.empty(max(nnz, 1), wp.float64, device)
    for c, b in enumerate(blocks):
        st, cloud = b.stencil, b.stencil.cloud
        nl = st.neighbors
        launch(
            ki.fill_surface_coupling, nf,
            inputs=[nl.offsets, nl.indices, st.role, cloud.source, *st.coefficients, cloud.x, cloud.n_real, nf, ns, _MODES[b.mode], wp.float64(b.parity), wp.float64(b.re),
                    fit.offsets, fit.columns, fit.ghost, fit.weights, table, bases[c], m, c * nf, offsets],
            outputs=[columns, values, rhs], device=device,
        )  # fmt: skip
    return offsets, columns, values, rhs, nnz


def _surface_entries(blocks: list, surface: list, n: int) -> sp.csr_matrix:
    """``surface``'s blocks as one ``(n, n)`` CSR over the stacked rows and columns (host; only the
    surface rows have entries)."""
    nf = blocks[0].nf
    rows, cols, vals = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)], [np.zeros(0)]
    for c, b in enumerate(blocks):
        for k, S in enumerate(surface[c]):
            if S is None or S.nnz == 0:
                continue
            coo = S.tocoo()
            rows.append(c * nf + b.surface.rows[coo.row]), cols.append(k * nf + coo.col), vals.append(coo.data)
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def viscous_multigrid(blocks: list, A: wps.BsrMatrix, nu_dt: float, preconditioner: str = "auto", kept: LaggedHierarchy | None = None) -> AggregationAMG | None:
    """The aggregation multigrid cycle (:mod:`warp_lsmps.multigrid`) for the stacked system
    (1 - nu dt L) u = b of :func:`viscous_system`, or None for Jacobi. ``"auto"``: multigrid from
    AMG_MIN_UNKNOWNS unknowns on, where nu dt / l0^2 >= VISCOUS_AMG_MIN_DIFFUSION (below it the
    matrix is close to the identity and Jacobi converges in a few iterations; with a ``kept``
    hierarchy too: on the CPU it cut W-B's iterations 52 -> 16 but not its step, 328 -> 357 ms);
    the components' unknowns are kept in separate aggregates. ``kept``: a :class:`warp_lsmps.multigrid.LaggedHierarchy` of this kind
    of system, kept across time steps (its hierarchy refreshed with A instead of rebuilt)."""
    if preconditioner not in PRECONDITIONERS:
        raise ValueError(f"preconditioner must be one of {PRECONDITIONERS}; got {preconditioner!r}")
    st = blocks[0].stencil
    nf, m = blocks[0].nf, len(blocks)
    if preconditioner == "jacobi" or (preconditioner == "auto" and (m * nf < AMG_MIN_UNKNOWNS or nu_dt / st.rs**2 < VISCOUS_AMG_MIN_DIFFUSION)):
        return None
    if kept is not None and not kept.stale(A):
        return kept.get(A, None, None, st.rs)  # refreshed with A: no maps to upload
    rows = wp.array(np.tile(np.arange(nf, dtype=np.int32), m), dtype=wp.int32, device=A.device)
    block = wp.array(np.repeat(np.arange(m, dtype=np.int32), nf), dtype=wp.int32, device=A.device)
    if kept is not None:
        return kept.get(A, st.cloud.x, rows, st.rs, block=block, n_blocks=m)
    return AggregationAMG(A, st.cloud.x, rows, st.rs, block=block, n_blocks=m)


def solve_viscous_rows(blocks: list, surface, surface_rhs: list | None, u_explicit: np.ndarray, known: list, *, nu_dt: float, device, backend: str = "auto", atol: float = 0.0, preconditioner: str = "auto", replay=None, x0=None, kept=None, storage=None, defer=None, sizes=None) -> "tuple[np.ndarray, SolveReport | PendingSolve]":
    """u* from the system of :func:`viscous_system` (arguments as there), solved as
    :func:`coupled_viscous_solve` does (warm start from u^E, VISCOUS_TOL, ``atol`` the absolute
    residual floor [m/s]), preconditioned by :func:`viscous_multigrid`. Returns u* stacked and
    the solve report. ``replay``: a :class:`warp_lsmps.linear_solvers.ReplayedSolve` kept
    for this kind of system between steps (used on CUDA where the cycle is not). ``x0``: the
    initial guess [m/s] (default u^E; the solver passes u^E plus the previous step's viscous
    correction); a device ``x0`` is the iterate itself, overwritten with u*. ``u_explicit``
    and ``known`` may be device arrays (``wp.array(float64)``; issue #6): u* is then returned on
    the device. ``kept``: the system's :class:`warp_lsmps.multigrid.LaggedHierarchy`
    (:func:`viscous_multigrid`), told the solve's iterations. ``storage``: as
    :func:`viscous_system`'s (the matrix's arrays). ``defer``: a second stream of the device or its current one
    (:func:`warp_lsmps.linear_solvers.solve`): the report is then a
    :class:`warp_lsmps.linear_solvers.PendingSolve`, and u* is not to be read before its
    ``result()``. ``sizes``: the system's :class:`warp_lsmps.buffers.LaggedSizes` (its surface
    entries and a replayed Jacobi solve's SELL-32 slots sized from earlier steps); after the
    report the caller asks ``sizes.overflowed()`` and, where True, solves again (the overflowed
    arrays are then sized exactly)."""
    A, b = viscous_system(blocks, surface, surface_rhs, u_explicit, known, nu_dt=nu_dt, device=device, storage=storage, sizes=sizes)
    on_device = isinstance(u_explicit, wp.array)
    if isinstance(x0, wp.array):
        x = x0  # the caller's own fresh array: no copy
    else:
        start = u_explicit if x0 is None else x0
        x = wp.clone(start) if isinstance(start, wp.array) else wp.array(np.ascontiguousarray(start, dtype=np.float64), dtype=wp.float64, device=device)
    amg = viscous_multigrid(blocks, A, nu_dt, preconditioner, kept) if backend != "direct" else None
    report = solve(A, b, x, backend=backend, tol=VISCOUS_TOL, atol=atol, preconditioner=amg, replay=replay, defer=defer, sizes=sizes)
    if kept is not None and amg is not None:
        if defer is not None:
            report.then(lambda r: kept.record(r.iterations))
        else:
            kept.record(report.iterations)
    if defer is not None:
        return x, report
    return (x if on_device else x.numpy()), report
