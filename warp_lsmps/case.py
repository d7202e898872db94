"""What a case hands to the solver: geometry, fluid, initial particles, walls, surface mesh."""

from dataclasses import dataclass, field

import numpy as np

from .rheology import LogConformation, OldroydB

#: the solver's point displacements (METHOD.md §3.2; ``warp_lsmps.solver.DISPLACEMENTS``)
CASE_DISPLACEMENTS = ("quasi-lagrangian", "lagrangian", "eulerian", "ale")
from .surface import NodeTag
from .walls import WallLine

__all__ = ["Fluid", "CaseSetup", "require_positive"]


def require_positive(parameters: dict, values: dict) -> None:
    """Raise ValueError naming the first of ``values`` that is not a finite number > 0.

    Args:
        parameters: a case's PARAMETERS table, ``name -> (default, unit, description)``.
        values: ``name -> value`` to check.
    """
    for name, v in values.items():
        if not (isinstance(v, (int, float, np.integer, np.floating)) and np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0 ({parameters[name][1]}); got {v!r}")


@dataclass(frozen=True)
class Fluid:
    """Fluid properties (SI).

    Attributes:
        rho: density [kg/m^3], > 0.
        mu: (solvent) dynamic viscosity [Pa s], >= 0.
        sigma: surface tension [N/m], >= 0.
        polymer: an :class:`~warp_lsmps.rheology.OldroydB` polymer (seed eq. 3), or None
            (Newtonian). Its ``mu_s`` must equal ``mu``: one solvent viscosity, stated twice
            so that the model's material functions (eta0, beta) are right on their own. With
            lam = 0 the polymer is the Newtonian limit: the solver then runs the fluid as
            Newtonian with viscosity mu + mu_p (:attr:`newtonian_viscosity`) and carries no stress.
    """

    rho: float
    mu: float = 0.0
    sigma: float = 0.0
    polymer: OldroydB | None = None

    def __post_init__(self):
        if not (np.isfinite(self.rho) and self.rho > 0):
            raise ValueError(f"rho must be a finite density > 0 kg/m^3; got {self.rho!r}")
        if not (np.isfinite(self.mu) and self.mu >= 0):
            raise ValueError(f"mu must be a finite viscosity >= 0 Pa s; got {self.mu!r}")
        if not (np.isfinite(self.sigma) and self.sigma >= 0):
            raise ValueError(f"sigma must be a finite surface tension >= 0 N/m; got {self.sigma!r}")
        if self.polymer is not None:
            if not isinstance(self.polymer, (OldroydB, LogConformation)):
                raise TypeError(f"polymer must be an OldroydB, Giesekus or PTT model (or its LogConformation), or None; got {type(self.polymer).__name__}")
            if self.polymer.mu_s != self.mu:
                raise ValueError(f"polymer.mu_s = {self.polymer.mu_s!r} Pa s must equal the solvent viscosity mu = {self.mu!r} Pa s")

    @property
    def viscoelastic(self) -> bool:
        """True when the solver must carry a polymer stress (a polymer with lam > 0 and mu_p > 0)."""
        return self.polymer is not None and self.polymer.is_viscoelastic

    @property
    def newtonian_viscosity(self) -> float:
        """The viscosity of the solver's explicit Laplacian [Pa s]: mu, plus mu_p when the polymer
        is in its Newtonian limit (lam = 0 or mu_p = 0, so no stress is carried)."""
        if self.polymer is not None and not self.polymer.is_viscoelastic:
            return self.mu + self.polymer.mu_p
        return self.mu


@dataclass
class CaseSetup:
    """Initial state and boundaries of a run, built by a case's ``make()``.

    Attributes:
        name: case name. geometry: ``"planar"`` (x, y) or ``"axisymmetric"`` (r, z) with swirl.
        l0: particle spacing [m]. fluid: :class:`Fluid`. gravity: (g_x, g_y) [m/s^2].
        particles: ``(N, 2)`` fluid particle positions [m]. velocity: ``(N, 2)`` in-plane
        velocity [m/s] ((u_x, u_y) or (u_r, u_z)). swirl: ``(N,)`` u_theta [m/s] (axisymmetric).
        surface: ``(Ns, 2)`` surface nodes, liquid on the left [m]. surface_tags: :class:`NodeTag`.
        surface_walls: index into ``walls`` of the wall each end node slides on (or None).
        closure: corner points that close the liquid polygon after the last surface node [m].
        walls: the :class:`WallLine` list. t_end: default end time [s]. params: the case's
        parameters (for metadata). report: ``report(sim) -> dict`` of errors against theory.
        pressure: ``(N,)`` initial particle pressure [Pa] (default 0): the warm start of the first
        solve and the pressure of the first Heun stage. damping: ``(rate [1/s], until [s])`` of
        in-plane velocity damping for start-up transients (METHOD.md §8 option (b)), or None.
        periodic: per axis ``None`` or ``(lo, hi)`` [m]: the box is periodic along that axis
            (planar only; METHOD.md §9.3). Particles must lie in ``[lo, hi)``.
        stress: ``(N, 3, 3)`` initial polymer stress [Pa] in physical components (planar: the
            upper 2x2 block; axisymmetric: (r, theta, z)), symmetric; default 0. Only for a
            viscoelastic fluid (:attr:`Fluid.viscoelastic`).
        viscosity: the solver's default treatment of the solvent viscosity, ``"explicit"`` or
            ``"implicit"`` (METHOD.md §3.4; ``Simulation(viscosity=...)`` overrides it).
        volume_correction: the solver's default for the surface volume correction (METHOD.md §4.5).
        predictor: what ``Simulation(predictor="auto")`` picks: ``"euler"``, ``"heun"`` or
            ``"auto"`` (default: the solver's rule, Heun where the flow rotates).
        surface_filter: what ``Simulation(surface_filter=None)`` uses, a strength in [0, 1/16], or
            None (default: the solver's rule, 1/16 without surface tension, 0 with it); e.g. the
            axisymmetric drop asks for 1/16 (its poles need it, docs/validation.md).
        contact_pressure: what ``Simulation(contact_pressure=None)`` uses: whether the contact
            nodes carry their P_s in the pressure stencils, or None (default: the solver's rule,
            with surface tension only; docs/sloshing_notes.md §7).
        displacement: what ``Simulation(displacement=None)`` uses, one of the solver's
            displacements, or None (default: ``"quasi-lagrangian"``); the fixed-domain cases
            (Couette, start-up Poiseuille) ask for ``"eulerian"``, on which their theory and
            tests are built.
        guard: ``guard(sim) -> str | None``, the case's check after every step for a failure
            that stays finite (so the solver's own guards miss it), or None: the time-step
            cut-back (:mod:`warp_lsmps.cutback`, ``warp-lsmps run --cutbacks N``) counts a message
            as a failed step; a run without cut-backs does not call it.
        end: ``end(sim) -> str | None``, where the case ends before its ``t_end``: None while it
            goes on, else why it ends (e.g. the dam break's first impact on the far wall, past
            which the surface mesh, one contact line on the floor, does not follow the liquid).
            ``warp-lsmps run`` and ``Simulation.run`` check it before every step and stop there as a
            complete run (the CLI's last line gives the reason, ``Simulation.ended`` holds it);
            ``Simulation.step()`` does not call it.

    A closed domain has no surface mesh: ``surface`` is ``(0, 2)``, ``surface_tags`` empty,
    ``surface_walls = (None, None)`` and ``closure`` the whole boundary polygon (counter-clockwise),
    so the enclosed volume stays constant. The solver then pins the pressure gauge.
    """

    name: str
    geometry: str
    l0: float
    fluid: Fluid
    gravity: tuple[float, float]
    particles: np.ndarray
    velocity: np.ndarray
    surface: np.ndarray
    surface_tags: np.ndarray
    surface_walls: tuple
    closure: np.ndarray
    walls: list[WallLine]
    t_end: float
    params: dict = field(default_factory=dict)
    report: object = None
    swirl: np.ndarray | None = None
    pressure: np.ndarray | None = None
    damping: tuple | None = None
    periodic: tuple | None = None
    stress: np.ndarray | None = None
    viscosity: str = "explicit"
    volume_correction: bool = False
    predictor: str = "auto"
    surface_filter: float | None = None
    contact_pressure: bool | None = None
    displacement: str | None = None
    guard: object = None
    end: object = None

    def __post_init__(self):
        if self.predictor not in ("auto", "euler", "heun"):
            raise ValueError(f"predictor must be 'auto', 'euler' or 'heun'; got {self.predictor!r}")
        if self.surface_filter is not None and not (isinstance(self.surface_filter, (int, float)) and 0.0 <= self.surface_filter <= 1.0 / 16):
            raise ValueError(f"surface_filter must be None or lie in [0, 1/16]; got {self.surface_filter!r}")
        if self.contact_pressure is not None and not isinstance(self.contact_pressure, (bool, np.bool_)):
            raise ValueError(f"contact_pressure must be None, True or False; got {self.contact_pressure!r}")
        if self.displacement is not None and self.displacement not in CASE_DISPLACEMENTS:
            raise ValueError(f"displacement must be None or one of {CASE_DISPLACEMENTS}; got {self.displacement!r}")
        if self.guard is not None and not callable(self.guard):
            raise ValueError(f"guard must be None or a callable guard(sim) -> str | None; got {self.guard!r}")
        if self.end is not None and not callable(self.end):
            raise ValueError(f"end must be None or a callable end(sim) -> str | None; got {self.end!r}")
        if self.geometry not in ("planar", "axisymmetric"):
            raise ValueError(f"geometry must be 'planar' or 'axisymmetric'; got {self.geometry!r}")
        if not (np.isfinite(self.l0) and self.l0 > 0):
            raise ValueError(f"l0 must be a finite spacing > 0 m; got {self.l0!r}")
        self.particles = np.asarray(self.particles, dtype=float)
        self.velocity = np.asarray(self.velocity, dtype=float)
        self.surface = np.asarray(self.surface, dtype=float).reshape(-1, 2)
        self.surface_tags = np.asarray(self.surface_tags, dtype=np.int32)
        if self.velocity.shape != self.particles.shape:
            raise ValueError("velocity must have the shape of particles")
        self.swirl = np.zeros(len(self.particles)) if self.swirl is None else np.asarray(self.swirl, dtype=float)
        if self.swirl.shape != (len(self.particles),):
            raise ValueError("swirl must have one value per particle")
        if self.pressure is not None and np.shape(self.pressure) != (len(self.particles),):
            raise ValueError("pressure must have one value per particle")
        if self.geometry == "planar" and np.any(self.swirl):
            raise ValueError("swirl (u_theta) is only defined in axisymmetric geometry")
        if self.geometry == "axisymmetric" and np.min(self.particles[:, 0]) <= 0:
            raise ValueError("axisymmetric particles must have r > 0 (METHOD.md §2.4)")
        if len(self.surface_tags) != len(self.surface):
            raise ValueError("surface_tags must have one tag per surface node")
        for end, w in zip((0, -1), self.surface_walls):
            tagged = len(self.surface) > 0 and self.surface_tags[end] == NodeTag.CONTACT
            if tagged != (w is not None):
                raise ValueError("surface_walls must name a wall exactly for CONTACT end nodes")
        if len(self.surface) == 1:
            raise ValueError("a surface mesh needs at least 2 nodes (or none for a closed domain)")
        if len(self.surface) == 0:
            c = np.asarray(self.closure, dtype=float).reshape(-1, 2)
            area = 0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
            if not area > 0:
                raise ValueError("without a surface mesh, closure must be the counter-clockwise boundary polygon of the closed domain (m)")
        if self.periodic is not None:
            self._check_periodic()
        if self.stress is not None:
            self.stress = np.asarray(self.stress, dtype=float)
            if not self.fluid.viscoelastic:
                raise ValueError("an initial stress needs a viscoelastic fluid (Fluid.polymer with lam > 0 and mu_p > 0)")
            if self.stress.shape != (len(self.particles), 3, 3):
                raise ValueError(f"stress must have shape (N, 3, 3) = ({len(self.particles)}, 3, 3) Pa; got {self.stress.shape}")
            if not (np.all(np.isfinite(self.stress)) and np.allclose(self.stress, np.swapaxes(self.stress, 1, 2))):
                raise ValueError("stress must be finite and symmetric (Pa)")

    def _check_periodic(self):
        if self.geometry != "planar":
            raise ValueError("periodic boxes are planar only (periodic images carry parity +1; METHOD.md §2.4)")
        if len(self.surface):
            raise ValueError("periodic boxes with a surface mesh are not supported")
        if len(self.periodic) != 2:
            raise ValueError(f"periodic must give one entry per axis (x, y); got {self.periodic!r}")
        for axis, box in enumerate(self.periodic):
            if box is None:
                continue
            lo, hi = (float(v) for v in box)
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise ValueError(f"periodic box of axis {axis} must be (lo, hi) in m with hi > lo; got {box!r}")
            c = self.particles[:, axis]
            if np.any((c < lo) | (c >= hi)):
                raise ValueError(f"particles must lie in the periodic interval [{lo}, {hi}) m of axis {axis}")
