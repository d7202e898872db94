"""The surface fits as one CSR of rows (``_WidenedFit.fit_rows``; issue #6).

The solver's type-B fits at surface and wall nodes mix three kinds of rows (METHOD.md §1.3, §1.6):
the near fit over r_e, a wider refit over SURFACE_FIT_RE l0 where the near one is ill
conditioned, and a Shepard average where the wide one is too. ``fit_rows`` lays all of them out
as one CSR of (value, d_a, d_b) weights with the mirror-ghost pairs flagged, and three device
paths read it: the implicit viscosity's surface entries, ``values_into`` and ``apply_rows``. Each
must give what the fit itself gives (``value_matrix``, ``apply``) for every kind of row.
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
    offsets, cols, ghost, w = fr.offsets.numpy(), fr.columns.numpy()[: fr.nnz], fr.ghost.numpy()[: fr.nnz], fr.weights.numpy()[: fr.nnz]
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
    """Rebuilt as sparse matrices, the rows' weights (ghost pairs times the parity) must be the
    fit's value matrices of all three columns for both parities, to round-off (duplicate pairs
    are summed in another order): for a fit with every kind of row (built on the host) and for
    the step's own surface fit, whose rows are all near ones (built on the device)."""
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
