"""The surface fits as one CSR of rows (``_WidenedFit.fit_rows``; issue #6).

The solver's type-B fits at surface and wall nodes mix three kinds of rows (METHOD.md §1.3, §1.6):
the near fit over r_e, a wider refit over SURFACE_FIT_RE l0 where the near one is ill
conditioned, and a Shepard average where the wide one is too. The device picks each row's kind
(``kernels.lsmps.fit_choice``) and ``fit_rows`` lays all of them out on the device as one CSR of
(value, d_a, d_b) weights with the mirror-ghost pairs flagged; three device paths read it: the
implicit viscosity's surface entries, ``values_into`` and ``apply_rows``. Each must give what the
host forms give (``value_matrix``, ``apply``: the Lebesgue constants and the Shepard search of the
host, cKDTree) for every kind of row.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from warp_lsmps.cases import dam_break, droplet
from warp_lsmps.cloud import PointKind
from warp_lsmps.solver import Simulation, _WidenedFit
from warp_lsmps.stencil import Role

from conftest import DEVICE
from test_viscosity import _frozen_step_operators

#: the fit's sums run in one order everywhere but in apply's Shepard rows (a numpy dot): round-off
RTOL = 1e-13


def _mixed_fit(make):
    """A fit at query points of all three kinds: the surface nodes (near fits), the nodes moved
    l0 out along their normal (wide refits) and 2 l0 out (Shepard rows: measured on the coarse dam
    break, 27 of 31 there)."""
    sim = Simulation(make(), device=DEVICE)
    for _ in range(2):
        sim.step()
    _, _, vel, _, _ = _frozen_step_operators(sim)
    cloud = vel[0].cloud
    nf = len(sim.x)
    kind = np.full(cloud.n_real, PointKind.WALL)
    kind[:nf] = PointKind.FLUID
    role = np.where(kind == PointKind.FLUID, Role.VALUE, Role.EXCLUDED).astype(np.int32)
    sn, _ = sim._surface_geometry()
    at = np.vstack([sim.xs + d * sim.l0 * sn for d in (0.0, 1.0, 2.0)])
    if sim.axisymmetric:
        at[:, 0] = np.maximum(at[:, 0], 0.0)
    fit = _WidenedFit(sim, cloud, at, role, value_prefix=nf)
    return sim, cloud, fit, nf


CASES = pytest.mark.parametrize("make", [lambda: dam_break.make(coarse=True), lambda: droplet.make(coarse=True)], ids=["dam_break", "droplet"])


def _assert_rows_are_value_matrices(sim, fit, nf):
    fr = fit.fit_rows(nf)
    offsets = fr.offsets.numpy()
    nnz = int(offsets[-1])
    cols, ghost, w = fr.columns.numpy()[:nnz], fr.ghost.numpy()[:nnz], fr.weights.numpy()[:nnz]
    rows = np.repeat(np.arange(fit.n), np.diff(offsets))
    for parity in (1.0, -1.0):
        for column in range(3):
            got = sp.csr_matrix((w[:, column] * np.where(ghost != 0, parity, 1.0), (rows, cols)), shape=(fit.n, nf))
            expected = fit.value_matrix(parity, nf, column)
            assert abs(got - expected).max() <= RTOL * abs(expected).max(), (parity, column)
    if sim.axisymmetric:
        assert np.any(ghost != 0)  # the droplet's axis: mirror-ghost pairs, where the parity acts


@CASES
def test_fit_rows_are_the_value_matrices(make):
    """Rebuilt as sparse matrices, the device-built rows' weights (ghost pairs times the parity)
    must be the fit's host value matrices of all three columns for both parities, to round-off
    (duplicate pairs and the Shepard sums are summed in another order): for a fit with every kind
    of row and for the step's own surface fit, whose rows are all near ones."""
    sim, cloud, fit, nf = _mixed_fit(make)
    assert fit.wide is not None and fit.shepard is not None and fit.retry.size < fit.n  # every kind of row
    _assert_rows_are_value_matrices(sim, fit, nf)
    own = _frozen_step_operators(sim)[4]
    assert own.retry.size == 0
    _assert_rows_are_value_matrices(sim, own, nf)


@CASES
def test_values_into_and_apply_rows_are_the_fit(make):
    """For random fields, ``values_into`` must write the fitted values (``apply``'s column 0)
    and ``apply_rows`` the values and gradients of all fields at once, with their parities."""
    sim, cloud, fit, nf = _mixed_fit(make)
    rng = np.random.default_rng(7)
    parities = (1.0, -1.0, 1.0)
    fields = np.zeros((3, cloud.n_real))
    fields[:, :nf] = rng.normal(size=(3, nf))
    F = sim._array(fields.ravel()).reshape((3, cloud.n_real))
    rows = fit.apply_rows(F, parities)
    for c, parity in enumerate(parities):
        expected = fit.apply(F[c], parity=parity)[:, :3]
        assert np.max(np.abs(rows[c] - expected)) <= RTOL * np.max(np.abs(expected)), c
        out = sim._array(np.full(nf + fit.n, np.nan))
        fit.values_into(F[c], out, nf, parity=parity)
        got = out.numpy()
        assert np.all(np.isnan(got[:nf]))  # only the slots from the offset on are written
        assert np.max(np.abs(got[nf:] - expected[:, 0])) <= RTOL * np.max(np.abs(expected[:, 0])), c


def _host_lebesgue(st):
    """sum_j |alpha_qj[0]| per query on the host, inf for an isolated fit (no pairs, or < 0.5)."""
    off = st.neighbors.offsets.numpy()
    a = np.abs(st.alpha.numpy()[: off[-1], 0])
    leb = np.array([a[off[q] : off[q + 1]].sum() for q in range(len(off) - 1)])
    leb[(np.diff(off) == 0) | (leb < 0.5)] = np.inf
    return leb


@CASES
def test_device_choice_is_the_host_lebesgue_test(make):
    """The device's choice per query must be the host's reading of METHOD.md §1.6: the near fit
    where its Lebesgue constant is at most FIT_MAX_LEBESGUE, else the wide refit where that one's
    is, else Shepard (the mixed fit has all three)."""
    from warp_lsmps.solver import FIT_MAX_LEBESGUE

    sim, cloud, fit, nf = _mixed_fit(make)
    near_bad = _host_lebesgue(fit.near) > FIT_MAX_LEBESGUE
    wide_bad = _host_lebesgue(fit.wide) > FIT_MAX_LEBESGUE
    expected = np.where(near_bad, np.where(wide_bad, 2, 1), 0)
    got = fit.choice.numpy()[: fit.n]
    assert np.array_equal(got, expected)
    assert set(np.unique(got)) == {0, 1, 2}


def test_isolated_query_takes_the_nearest_particle():
    """A query with no particle within the wide radius gets a Shepard row of one entry, the
    nearest particle with weight 1 (and zero gradient), as the host's search gives."""
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    sim.step()
    _, _, vel, _, _ = _frozen_step_operators(sim)
    cloud = vel[0].cloud
    nf = len(sim.x)
    role = np.where(np.arange(cloud.n_real) < nf, Role.VALUE, Role.EXCLUDED).astype(np.int32)
    x = sim.x
    far = np.array([[x[:, 0].max() + 10 * sim.l0, x[:, 1].max() + 10 * sim.l0], sim.xs[0]])  # far out, and a surface node
    fit = _WidenedFit(sim, cloud, far, role, value_prefix=nf)
    assert fit.choice.numpy()[0] == 2
    fr = fit.fit_rows(nf)
    off = fr.offsets.numpy()
    assert off[1] - off[0] == 1
    nearest = int(np.argmin(np.linalg.norm(x - far[0], axis=1)))
    assert fr.columns.numpy()[0] == nearest
    assert np.array_equal(fr.weights.numpy()[0], [1.0, 0.0, 0.0])
    assert fit.shepard[0][0].tolist() == [nearest]  # the host's reference: the same particle
