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

Assembly is host-side (numpy / SciPy sparse) from the stencil coefficients; the solve goes through
:func:`warp_lsmps.linear_solvers.solve` (SciPy BiCGSTAB on the CPU, Warp BiCGSTAB on CUDA), Jacobi
preconditioned, warm-started from u^E, relative tolerance 1e-10. The matrix is an M-matrix-like
shift of the viscous Laplacian, diagonally dominant for dt nu / l0^2 of order 1, so a few tens of
iterations suffice.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import warp as wp
import warp.sparse as wps

from .linear_solvers import SolveReport, solve
from .stencil import Role, TypeAStencil

__all__ = ["viscous_operator", "ViscousOperator", "implicit_viscous_solve", "coupled_viscous_solve", "VISCOUS_TOL"]

VISCOUS_TOL = 1e-10  #: relative residual of the implicit viscous solves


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
