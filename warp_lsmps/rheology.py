"""Constitutive models of the liquid: Newtonian, Oldroyd-B, Giesekus and PTT (seed eqs. 1-3;
METHOD.md §0.1, §6.1, §6.4).

A model is a frozen dataclass that validates its parameters at construction and knows

* its material functions (eta0, beta, Psi_1,0, Psi_2,0, the climbing constant of METHOD.md §7.1),
* its time-step limit (METHOD.md §3.4, §6.1),
* how to launch its stress source on the device (:meth:`OldroydB.stress_source`), and how to
  check its conformation tensor (:meth:`OldroydB.conformation_min_eigenvalue`).

The solver only calls these methods. Giesekus and PTT (METHOD.md §6.4) are subclasses of
:class:`OldroydB` that change only the relaxation term (``_relaxation``: a model id and its
parameter for ``kernels/stress.py::model_relaxation``); a log-conformation form (METHOD.md §6.3)
would be a new class with its own update. The solver-side contract is :class:`PolymerModel`
(``stress_source`` + ``explicit_stress_update``).

Stress arrays are ``wp.array[wp.mat33d]`` in physical components, velocity gradients
``L_ij = d u_i / d x_j`` likewise (planar: upper 2x2 block; axisymmetric: (r, theta, z), with
L_r_theta = -u_theta / r and L_theta_theta = u_r / r as METHOD.md §2.1 writes them). See
``kernels/stress.py`` for exactly which terms the source contains.
"""

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import warp as wp

from . import copies, scratch
from .kernels import stress as ks
from .kernels.integrate import REDUCE_THREADS, reduce_dim
from .launches import launch

__all__ = [
    "Newtonian",
    "OldroydB",
    "Giesekus",
    "PTT",
    "LogConformation",
    "MODEL_NAMES",
    "polymer_model",
    "PolymerModel",
    "GEOMETRIES",
    "explicit_stress_update",
    "raise_if_nonfinite",
]

GEOMETRIES = {"planar": ks.GEOMETRY_PLANAR, "axisymmetric": ks.GEOMETRY_AXISYMMETRIC}


def _require(name: str, value, unit: str, *, positive: bool = False) -> float:
    """Return ``float(value)`` or raise ValueError naming the parameter, its value and the range."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = value > 0 if positive else value >= 0
    if not ok:
        bound = "> 0" if positive else ">= 0"
        raise ValueError(f"{name} must be a finite number {bound} {unit}; got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Newtonian:
    """Newtonian liquid, tau_p = 0 (seed eq. 1 with mu_p = 0).

    Args:
        mu_s: dynamic viscosity [Pa s], finite, >= 0.
    """

    mu_s: float

    def __post_init__(self):
        object.__setattr__(self, "mu_s", _require("mu_s", self.mu_s, "Pa s"))

    is_viscoelastic = False
    lam = 0.0  #: relaxation time [s]
    mu_p = 0.0  #: polymer viscosity [Pa s]

    @property
    def eta0(self) -> float:
        """Zero-shear viscosity mu_s [Pa s]."""
        return self.mu_s

    @property
    def first_normal_stress_coefficient(self) -> float:
        """Psi_1,0 = 0 [Pa s^2]."""
        return 0.0

    @property
    def second_normal_stress_coefficient(self) -> float:
        """Psi_2,0 = 0 [Pa s^2]."""
        return 0.0

    @property
    def climbing_constant(self) -> float:
        """beta_hat = Psi_1,0 / 2 + 2 Psi_2,0 = 0 [Pa s^2] (METHOD.md §7.1)."""
        return 0.0

    def time_step_limit(self, *, rho: float, l0: float) -> float:
        """No polymer-stress limit: ``inf`` [s] (the viscous limit of METHOD.md §3.4 is the solver's)."""
        return math.inf


@dataclass(frozen=True)
class OldroydB:
    """Oldroyd-B liquid: tau_s = 2 mu_s D, tau_p + lambda tau_p_ucd = 2 mu_p D (seed eq. 3;
    METHOD.md §0.1, §6.1). mu_s = 0 is the upper-convected Maxwell (UCM) model.

    Args:
        lam: relaxation time lambda [s], finite, >= 0. lambda = 0 is the Newtonian limit with
            viscosity mu_s + mu_p: it is accepted, but ``is_viscoelastic`` is then False and
            the stress source is not available (the solver runs it as Newtonian).
        mu_p: polymer viscosity [Pa s], finite, >= 0.
        mu_s: solvent viscosity [Pa s], finite, >= 0.
    """

    lam: float
    mu_p: float
    mu_s: float = 0.0

    _NAME = "Oldroyd-B"  #: the model's name in messages

    def __post_init__(self):
        object.__setattr__(self, "lam", _require("lam", self.lam, "s"))
        object.__setattr__(self, "mu_p", _require("mu_p", self.mu_p, "Pa s"))
        object.__setattr__(self, "mu_s", _require("mu_s", self.mu_s, "Pa s"))

    @property
    def is_viscoelastic(self) -> bool:
        """True when a polymer stress has to be carried: lambda > 0 and mu_p > 0."""
        return self.lam > 0 and self.mu_p > 0

    @property
    def eta0(self) -> float:
        """Zero-shear viscosity mu_s + mu_p [Pa s] (METHOD.md §0.1)."""
        return self.mu_s + self.mu_p

    @property
    def beta(self) -> float:
        """Viscosity ratio mu_s / eta0 [-] (METHOD.md §0.1); 1 when eta0 = 0."""
        return self.mu_s / self.eta0 if self.eta0 > 0 else 1.0

    @property
    def first_normal_stress_coefficient(self) -> float:
        """Psi_1,0 = 2 mu_p lambda [Pa s^2] (METHOD.md §2.3 checks, §6.5(1))."""
        return 2.0 * self.mu_p * self.lam

    @property
    def second_normal_stress_coefficient(self) -> float:
        """Psi_2,0 = 0 [Pa s^2] for Oldroyd-B (METHOD.md §2.3)."""
        return 0.0

    @property
    def climbing_constant(self) -> float:
        """beta_hat = Psi_1,0 / 2 + 2 Psi_2,0 = mu_p lambda [Pa s^2] (METHOD.md §7.1; seed eq. 29 corrected, §0.2)."""
        return 0.5 * self.first_normal_stress_coefficient + 2.0 * self.second_normal_stress_coefficient

    @property
    def elastic_modulus(self) -> float:
        """G = mu_p / lambda [Pa]; ``inf`` when lambda = 0."""
        return self.mu_p / self.lam if self.lam > 0 else math.inf

    def elastic_wave_speed(self, rho: float) -> float:
        """c_e = sqrt(mu_p / (rho lambda)) [m/s] (METHOD.md §6.1); rho [kg/m^3] > 0."""
        rho = _require("rho", rho, "kg/m^3", positive=True)
        return math.sqrt(self.elastic_modulus / rho)

    def time_step_limit(self, *, rho: float, l0: float, c_e: float = 0.5, accuracy: float = 0.05) -> float:
        """The polymer-stress bounds of METHOD.md §3.4 [s]: min(c_e l0 / c_e_wave, accuracy lambda).

        Args:
            rho: density [kg/m^3] > 0. l0: particle spacing [m] > 0.
            c_e: Courant number of the elastic shear wave sqrt(mu_p / (rho lambda)) (METHOD: about 0.5).
            accuracy: dt / lambda for accuracy of the explicit relaxation (METHOD §6.1: 0.05;
                explicit Euler is stable below 2).

        Returns ``inf`` when the model is not viscoelastic.
        """
        l0 = _require("l0", l0, "m", positive=True)
        _require("c_e", c_e, "-", positive=True)
        _require("accuracy", accuracy, "-", positive=True)
        if not self.is_viscoelastic:
            return math.inf
        return min(c_e * l0 / self.elastic_wave_speed(rho), accuracy * self.lam)

    # ------------------------------------------------------------------ device side

    def _require_viscoelastic(self):
        if not self.is_viscoelastic:
            raise ValueError(f"the Oldroyd-B stress needs lam > 0 s and mu_p > 0 Pa s; got lam = {self.lam!r}, mu_p = {self.mu_p!r} (run it as Newtonian)")

    def stress_source(self, L: wp.array, tau: wp.array, *, geometry: str, out: wp.array | None = None, nonfinite: wp.array | None = None) -> wp.array:
        """Launch ``kernels.stress.polymer_stress_source``: out_i = S(tau_i, L_i) + (2 mu_p D_i - tau_i) / lambda [Pa/s]
        (Oldroyd-B; :class:`Giesekus` and :class:`PTT` replace the relaxation term).

        The rate along a meridional particle path (METHOD.md §2.3): stretching, the basis-rotation
        (K) terms, relaxation; the (u_r d_r + u_z d_z) tau convection is the solver's.

        Args:
            L: ``wp.array[wp.mat33d]`` velocity gradient L_ij = d u_i / d x_j [1/s], physical components.
            tau: ``wp.array[wp.mat33d]`` polymer stress [Pa], symmetric.
            geometry: ``"planar"`` or ``"axisymmetric"``.
            out: optional preallocated ``wp.array[wp.mat33d]`` (same length and device).
            nonfinite: optional one-element ``wp.array[wp.int32]`` that counts particles with a
                non-finite rate; given, it is only accumulated (no sync: the caller checks it with
                :func:`raise_if_nonfinite` when it likes); omitted, a fresh counter is checked
                at once and FloatingPointError raised.
        """
        self._require_viscoelastic()
        g = _geometry(geometry)
        _require_mat33(L=L, tau=tau)
        if len(L) != len(tau):
            raise ValueError(f"L and tau must have the same length; got {len(L)} and {len(tau)}")
        model, param = self._relaxation()
        return _checked_launch(ks.polymer_stress_source, tau, [L, tau, g, wp.float64(self.lam), wp.float64(self.mu_p), model, wp.float64(param)], out, nonfinite, f"{self._NAME} stress source")

    def _relaxation(self) -> tuple:
        """(model id of ``kernels/stress.py``, its parameter) of the relaxation term."""
        return int(ks.MODEL_OLDROYD_B), 0.0

    transported = "stress"  #: what the solver carries and remaps (:class:`LogConformation`: psi)

    def to_transported(self, tau: wp.array) -> wp.array:
        """The field the solver carries and remaps: tau itself (see :class:`LogConformation`)."""
        return tau

    def from_transported(self, x: wp.array, *, nonfinite: wp.array | None = None) -> wp.array:
        return x

    def transported_rate(self, L: wp.array, x: wp.array, *, geometry: str, out: wp.array | None = None, nonfinite: wp.array | None = None) -> wp.array:
        """The rate of the carried field: :meth:`stress_source`."""
        return self.stress_source(L, x, geometry=geometry, out=out, nonfinite=nonfinite)

    def conformation_min_reduce(self, tau: wp.array, out: wp.array) -> wp.array:
        """:meth:`conformation_min_eigenvalue` reduced on the device into ``out`` (two float64, filled
        here): out[0] the minimum over the particles (+inf for none), out[1] +inf where every one
        is finite, else -1. No download: the caller reads the two numbers with its own (the
        solver with the remapped stress's check, issue #6)."""
        self._require_viscoelastic()
        _require_mat33(tau=tau)
        out.fill_(np.inf)
        if len(tau):
            n = len(tau)
            launch(ks.conformation_min_reduce, reduce_dim(n), inputs=[tau, wp.float64(self.lam / self.mu_p), n, REDUCE_THREADS], outputs=[out], device=tau.device)
        return out

    def conformation_min_eigenvalue(self, tau: wp.array, *, per_particle: bool = False):
        """Smallest eigenvalue of c = I + (lambda / mu_p) tau over all particles (METHOD.md §6.2).

        Args:
            tau: ``wp.array[wp.mat33d]`` polymer stress [Pa].
            per_particle: also return the ``(N,)`` numpy array of per-particle minima.

        Returns:
            The global minimum (dimensionless; must stay > 0), or ``(min, per_particle_array)``.

        Raises:
            FloatingPointError: if any tau_i is not finite (names how many and the first index).
        """
        self._require_viscoelastic()
        _require_mat33(tau=tau)
        scale = wp.float64(self.lam / self.mu_p)
        if not per_particle and len(tau):  # reduced on the device: two numbers to the host (issue #6)
            m, flag = copies.download(self.conformation_min_reduce(tau, scratch.empty(2, wp.float64, tau.device)))
            if flag == np.inf:
                return float(m)
        out = wp.empty(len(tau), dtype=wp.float64, device=tau.device)
        launch(ks.conformation_min_eigenvalue, len(tau), inputs=[tau, scale], outputs=[out], device=tau.device)
        e = out.numpy()
        bad = np.flatnonzero(~np.isfinite(e))
        if bad.size:
            raise FloatingPointError(f"polymer stress is not finite at {bad.size} of {e.size} particles (first index {bad[0]})")
        m = float(e.min(initial=np.inf))
        return (m, e) if per_particle else m


@dataclass(frozen=True)
class Giesekus(OldroydB):
    """Giesekus liquid: tau_p + lambda tau_p_ucd + (alpha lambda / mu_p) tau_p . tau_p = 2 mu_p D
    (METHOD.md §6.4): shear thinning and a second normal-stress difference, Psi_2,0 = -alpha mu_p
    lambda; alpha = 0 is Oldroyd-B.

    Args:
        lam, mu_p, mu_s: as :class:`OldroydB` [s, Pa s, Pa s].
        alpha: mobility factor [-], finite, in [0, 0.5] (above 0.5 the steady shear stress is
            non-monotonic: the model is not used there).
    """

    alpha: float = 0.0

    _NAME = "Giesekus"

    def __post_init__(self):
        super().__post_init__()
        a = self.alpha
        if not (isinstance(a, (int, float, np.integer, np.floating)) and not isinstance(a, bool) and math.isfinite(a) and 0.0 <= a <= 0.5):
            raise ValueError(f"alpha must be a finite mobility factor in [0, 0.5]; got {a!r}")
        object.__setattr__(self, "alpha", float(a))

    @property
    def second_normal_stress_coefficient(self) -> float:
        """Psi_2,0 = -alpha mu_p lambda [Pa s^2] (METHOD.md §6.4)."""
        return -self.alpha * self.mu_p * self.lam

    def _relaxation(self) -> tuple:
        return int(ks.MODEL_GIESEKUS), self.alpha


PTT_FORMS = ("linear", "exponential")


@dataclass(frozen=True)
class PTT(OldroydB):
    """Phan-Thien–Tanner liquid, upper-convected (no slip, xi = 0): f tau_p + lambda tau_p_ucd =
    2 mu_p D with f = 1 + (epsilon lambda / mu_p) tr tau_p (``form="linear"``) or
    exp((epsilon lambda / mu_p) tr tau_p) (``"exponential"``) (METHOD.md §6.4): shear thinning,
    a bounded extensional viscosity, Psi_2,0 = 0; epsilon = 0 is Oldroyd-B.

    Args:
        lam, mu_p, mu_s: as :class:`OldroydB` [s, Pa s, Pa s].
        epsilon: extensibility parameter [-], finite, >= 0 (typically 0.01-0.5).
        form: ``"linear"`` or ``"exponential"``.
    """

    epsilon: float = 0.0
    form: str = "linear"

    _NAME = "PTT"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "epsilon", _require("epsilon", self.epsilon, "(dimensionless)"))
        if self.form not in PTT_FORMS:
            raise ValueError(f"form must be one of {PTT_FORMS}; got {self.form!r}")

    def _relaxation(self) -> tuple:
        return int(ks.MODEL_PTT_LINEAR if self.form == "linear" else ks.MODEL_PTT_EXPONENTIAL), self.epsilon


@dataclass(frozen=True)
class LogConformation:
    """The log-conformation form (METHOD.md §6.3; Fattal & Kupferman 2004) of an
    :class:`OldroydB`, :class:`Giesekus` or :class:`PTT` model: the solver carries and remaps
    psi = log c, c = I + (lambda / mu_p) tau, instead of tau, and advances it by explicit Euler on
    its exact rate (``kernels/stress.py::log_conformation_rate``), so that c = e^psi stays positive
    definite whatever the step; tau = (mu_p / lambda)(e^psi - I) enters the momentum and the
    boundary conditions as before. The material functions, the time-step limit and the stress
    source of tau are the wrapped model's.

    Args:
        model: the constitutive model (viscoelastic: lam > 0, mu_p > 0).
    """

    model: OldroydB

    def __post_init__(self):
        if not isinstance(self.model, OldroydB):
            raise TypeError(f"model must be an OldroydB, Giesekus or PTT model; got {type(self.model).__name__}")
        if not self.model.is_viscoelastic:
            raise ValueError(f"the log-conformation form needs lam > 0 s and mu_p > 0 Pa s; got lam = {self.model.lam!r}, mu_p = {self.model.mu_p!r}")

    is_viscoelastic = True
    transported = "log-conformation"  #: what the solver carries and remaps: psi = log c

    def __getattr__(self, name):  # lam, mu_p, mu_s, eta0, the normal-stress coefficients, stress_source, time_step_limit, ...
        if name.startswith("__") or name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def to_transported(self, tau: wp.array, *, out: wp.array | None = None) -> wp.array:
        """psi = log(I + (lambda / mu_p) tau) [-]; raises FloatingPointError (naming how many
        particles) where c is not positive definite or tau not finite. ``out``: optional output
        (a mat33d array of tau's length, which may be tau itself; default a new one)."""
        _require_mat33(tau=tau)
        out = wp.empty_like(tau) if out is None else _same_length("out", out, tau)
        bad = scratch.zeros(1, wp.int32, tau.device)
        launch(ks.stress_to_log_conformation, len(tau), inputs=[tau, wp.float64(self.model.lam / self.model.mu_p)], outputs=[out, bad], device=tau.device)
        n = int(copies.download(bad)[0])
        if n:
            raise FloatingPointError(f"log-conformation: c = I + (lam / mu_p) tau is not positive definite (or tau not finite) at {n} of {len(tau)} particles")
        return out

    def from_transported(self, psi: wp.array, *, out: wp.array | None = None, nonfinite: wp.array | None = None) -> wp.array:
        """tau = (mu_p / lambda)(e^psi - I) [Pa]. ``out``: optional output (a mat33d array of
        psi's length, which may be psi itself; default a new one)."""
        _require_mat33(psi=psi)
        if out is not None:
            _same_length("out", out, psi)
        return _checked_launch(ks.log_conformation_to_stress, psi, [psi, wp.float64(self.model.mu_p / self.model.lam)], out, nonfinite, "log-conformation: tau from psi")

    def transported_rate(self, L: wp.array, psi: wp.array, *, geometry: str, out: wp.array | None = None, nonfinite: wp.array | None = None) -> wp.array:
        """d psi / dt along a meridional path [1/s] (``kernels/stress.py::log_conformation_rate``;
        the meridional convection is the solver's, as for :meth:`OldroydB.stress_source`)."""
        g = _geometry(geometry)
        _require_mat33(L=L, psi=psi)
        if len(L) != len(psi):
            raise ValueError(f"L and psi must have the same length; got {len(L)} and {len(psi)}")
        model, param = self.model._relaxation()
        return _checked_launch(ks.log_conformation_rate, psi, [L, psi, g, wp.float64(self.model.lam), model, wp.float64(param)], out, nonfinite, "log-conformation rate")


MODEL_NAMES = ("oldroyd-b", "giesekus", "ptt-linear", "ptt-exponential")


def polymer_model(model: str, *, lam: float, mu_p: float, mu_s: float = 0.0, alpha: float = 0.0, epsilon: float = 0.0, log_conformation: bool = False):
    """The polymer model named ``model`` (:data:`MODEL_NAMES`; METHOD.md §6.1, §6.4) with its
    parameter, alpha (Giesekus, [0, 0.5]) or epsilon (PTT, >= 0) [-], the other left at 0;
    ``log_conformation`` (a bool) wraps a viscoelastic one (lam > 0, mu_p > 0) in
    :class:`LogConformation` (§6.3; the Newtonian limit carries no stress to wrap). lam [s],
    mu_p, mu_s [Pa s]. Every argument is checked also in the Newtonian limit."""
    if model not in MODEL_NAMES:
        raise ValueError(f"model must be one of {MODEL_NAMES}; got {model!r}")
    if alpha and model != "giesekus":
        raise ValueError(f"alpha (Giesekus mobility) applies to model='giesekus' only; got alpha = {alpha!r} with model = {model!r}")
    if epsilon and not model.startswith("ptt"):
        raise ValueError(f"epsilon (PTT extensibility) applies to model='ptt-linear' / 'ptt-exponential' only; got epsilon = {epsilon!r} with model = {model!r}")
    if not isinstance(log_conformation, (bool, np.bool_)):
        raise ValueError(f"log_conformation must be True or False; got {log_conformation!r}")
    if model == "giesekus":
        m = Giesekus(lam=lam, mu_p=mu_p, mu_s=mu_s, alpha=alpha)
    elif model.startswith("ptt"):
        m = PTT(lam=lam, mu_p=mu_p, mu_s=mu_s, epsilon=epsilon, form=model[len("ptt-"):])
    else:
        m = OldroydB(lam=lam, mu_p=mu_p, mu_s=mu_s)
    return LogConformation(m) if (log_conformation and m.is_viscoelastic) else m


@runtime_checkable
class PolymerModel(Protocol):
    """What the solver needs from a viscoelastic model (:class:`OldroydB`, :class:`Giesekus`, :class:`PTT`)."""

    lam: float
    mu_p: float
    mu_s: float
    is_viscoelastic: bool

    def stress_source(self, L: wp.array, tau: wp.array, *, geometry: str, out: wp.array | None = None, nonfinite: wp.array | None = None) -> wp.array: ...

    def conformation_min_eigenvalue(self, tau: wp.array, *, per_particle: bool = False): ...

    def conformation_min_reduce(self, tau: wp.array, out: wp.array) -> wp.array: ...

    def time_step_limit(self, *, rho: float, l0: float) -> float: ...


def explicit_stress_update(tau: wp.array, rate: wp.array, dt: float, *, out: wp.array | None = None, nonfinite: wp.array | None = None) -> wp.array:
    """tau^{n+1} = tau^n + dt rate (explicit Euler; METHOD.md §3.1 step 3, §6.1) [Pa].

    Args:
        tau: ``wp.array[wp.mat33d]`` stress [Pa]. rate: ``wp.array[wp.mat33d]`` [Pa/s], e.g. from
            :meth:`OldroydB.stress_source` plus the solver's convective term.
        dt: time step [s] > 0. out: optional output (may be ``tau`` itself).
        nonfinite: optional one-element ``wp.array[wp.int32]`` counter, as in
            :meth:`OldroydB.stress_source` (omitted: checked at once, FloatingPointError).
    """
    dt = _require("dt", dt, "s", positive=True)
    _require_mat33(tau=tau, rate=rate)
    if len(rate) != len(tau):
        raise ValueError(f"tau and rate must have the same length; got {len(tau)} and {len(rate)}")
    return _checked_launch(ks.explicit_stress_update, tau, [tau, rate, wp.float64(dt)], out, nonfinite, "explicit stress update")


def _checked_launch(kernel, like: wp.array, inputs: list, out, nonfinite, what: str) -> wp.array:
    """Launch a per-particle stress kernel whose outputs are (out, a one-element non-finite
    counter): ``out`` defaults to an array like ``like``; without a caller's ``nonfinite``
    counter a fresh one is checked at once (:func:`raise_if_nonfinite`, message ``what``)."""
    out = wp.empty_like(like) if out is None else out  # (fresh: a caller may keep it, e.g. as the state)
    counter = scratch.zeros(1, wp.int32, like.device) if nonfinite is None else nonfinite
    launch(kernel, len(like), inputs=inputs, outputs=[out, counter], device=like.device)
    if nonfinite is None:
        raise_if_nonfinite(counter, what)
    return out


def raise_if_nonfinite(nonfinite: wp.array, what: str) -> None:
    """Raise FloatingPointError if the device counter ``nonfinite[0]`` of a stress kernel is non-zero."""
    raise_if_counted(int(copies.download(nonfinite)[0]), what)


def raise_if_counted(n: int, what: str) -> None:
    """:func:`raise_if_nonfinite` on a count already on the host (``n`` particles whose stress
    came out non-finite)."""
    if n:
        raise FloatingPointError(f"{what}: {n} particle(s) produced a non-finite stress (check dt against time_step_limit, and the velocity gradient)")


def _geometry(geometry: str) -> int:
    try:
        return GEOMETRIES[geometry]
    except KeyError:
        raise ValueError(f"geometry must be 'planar' or 'axisymmetric'; got {geometry!r}") from None


def _same_length(name: str, out, like: wp.array) -> wp.array:
    """``out`` checked as an output for ``like``: a mat33d ``wp.array`` of its length and device."""
    _require_mat33(**{name: out})
    if out.shape != like.shape or out.device != like.device:
        raise ValueError(f"{name} must have shape {like.shape} on {like.device}; got {out.shape} on {out.device}")
    return out


def _require_mat33(**arrays):
    for name, a in arrays.items():
        if not isinstance(a, wp.array) or a.dtype != wp.mat33d:
            raise TypeError(f"{name} must be a wp.array of wp.mat33d; got {getattr(a, 'dtype', type(a))!r}")
