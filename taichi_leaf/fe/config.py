"""Frozen parameter dataclasses, validated in Python before any kernel runs."""

import math
from dataclasses import dataclass


def _require(cond, name, value, why):
    if not cond:
        raise ValueError(f"{name}={value!r}: {why}")


@dataclass(frozen=True)
class Material:
    """Linear elastic isotropic material in SI units (Pa, kg/m^3).

    Default: spring steel 50HSA of the paper (E = 2.03e5 MPa), nu = 0.3, rho = 7850 kg/m^3.
    """

    E: float = 2.03e11
    nu: float = 0.3
    rho: float = 7850.0

    def __post_init__(self):
        for name in ("E", "nu", "rho"):
            _require(math.isfinite(getattr(self, name)), f"Material.{name}", getattr(self, name),
                     "must be a finite number")
        _require(self.E > 0, "Material.E", self.E, "Young's modulus must be > 0 Pa")
        _require(-1.0 < self.nu < 0.5, "Material.nu", self.nu, "Poisson's ratio must lie in (-1, 0.5)")
        _require(self.rho > 0, "Material.rho", self.rho, "density must be > 0 kg/m^3")

    @property
    def lam(self):
        """Lame's first parameter."""
        return self.E * self.nu / ((1 + self.nu) * (1 - 2 * self.nu))

    @property
    def mu(self):
        """Shear modulus G."""
        return self.E / (2 * (1 + self.nu))

    @property
    def bulk(self):
        """Bulk modulus K."""
        return self.E / (3 * (1 - 2 * self.nu))

    @property
    def wave_speed(self):
        """Dilatational wave speed c = sqrt(E (1-nu) / ((1+nu)(1-2nu) rho)) (LS-DYNA theory manual)."""
        return math.sqrt((self.lam + 2 * self.mu) / self.rho)


@dataclass(frozen=True)
class Solver:
    """Time integration settings.

    dt: requested step (s); None = safety * critical step. A request above the stable step is refused.
    dt_safety: factor on the critical step (LS-DYNA TSSFAC, 0.9).
    mass_scaling_dt: if set, elements whose stable step is below this target get added mass so
        that they reach it (LS-DYNA DT2MS); the added mass is reported.
    fibre_scaling_dt: if set, selective mass scaling of the through-thickness fibres of thin elements
        (``mass_scaling``) brings the measured stable step to this target without adding mass;
        refused when the in-plane mesh or the contact cannot reach it.
    fibre_scaling_fit: lower fibre_scaling_dt to what the model allows (0.97 of the frozen-fibre limit, and
        then until the in-plane modes below 200 Hz move < 1 %) instead of refusing it: the road runs'
        default, which any spring can take.
    damping_alpha: mass-proportional damping coefficient (1/s), f = -alpha m v; 0 = off.
    energy_every: steps between energy samples (and instability checks).
    contact_search_every: steps between contact bucket searches (LS-DYNA BSORT).
    contact_skip_speed: bound (m/s) on how fast an open contact node closes on its segment: a node open
        by d is not projected again for d / (contact_skip_speed x dt) - 2 steps, nor beyond the next search
        (inf: every node every step). A node found pressed in where its skip ends makes State.advance warn.
    """

    dt: float = None
    dt_safety: float = 0.9
    mass_scaling_dt: float = None
    fibre_scaling_dt: float = None
    fibre_scaling_fit: bool = False
    damping_alpha: float = 0.0
    energy_every: int = 200
    contact_search_every: int = 10
    contact_skip_speed: float = 5.0

    def __post_init__(self):
        if self.dt is not None:
            _require(math.isfinite(self.dt) and self.dt > 0, "Solver.dt", self.dt, "must be > 0 s")
        _require(0 < self.dt_safety <= 1, "Solver.dt_safety", self.dt_safety, "must lie in (0, 1]")
        if self.mass_scaling_dt is not None:
            _require(math.isfinite(self.mass_scaling_dt) and self.mass_scaling_dt > 0,
                     "Solver.mass_scaling_dt", self.mass_scaling_dt, "must be > 0 s")
        if self.fibre_scaling_dt is not None:
            _require(math.isfinite(self.fibre_scaling_dt) and self.fibre_scaling_dt > 0,
                     "Solver.fibre_scaling_dt", self.fibre_scaling_dt, "must be > 0 s")
            _require(self.mass_scaling_dt is None, "Solver.fibre_scaling_dt", self.fibre_scaling_dt,
                     "choose one of mass_scaling_dt (adds mass) and fibre_scaling_dt (adds none)")
        _require(math.isfinite(self.damping_alpha) and self.damping_alpha >= 0,
                 "Solver.damping_alpha", self.damping_alpha, "must be >= 0 1/s")
        _require(int(self.energy_every) == self.energy_every and self.energy_every >= 1,
                 "Solver.energy_every", self.energy_every, "must be an integer >= 1")
        _require(self.contact_skip_speed > 0, "Solver.contact_skip_speed", self.contact_skip_speed,
                 "must be > 0 m/s (inf: never skip)")
        _require(int(self.contact_search_every) == self.contact_search_every and self.contact_search_every >= 1,
                 "Solver.contact_search_every", self.contact_search_every, "must be an integer >= 1")
