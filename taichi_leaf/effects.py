"""Effect library of the diagnosis (``taichi_leaf.diagnose``): physical effects that can be switched on in
the stand model, each with its parameters and their bounds.

A forward run takes a ``Variant``: the interleaf friction law, the spring's leaf clearance and a linear
dashpot in parallel with the spring. ``apply`` switches an effect on over a baseline Variant;
``baseline_values`` reads an effect's parameters off the baseline (they must lie within the bounds).

* ``interleaf_friction``: Coulomb friction between the leaves, one mu (mu_s = mu_k);
* ``static_kinetic_friction``: mu_s, mu_k and the decay gamma of the paper's eq. (2);
* ``leaf_clearance``: ``Spring.clearance`` (``spring.free_leaves``): the lower leaves' tips lowered, apart
  until the spring is loaded; the only effect that changes the mesh (its own preload per value);
* ``viscous_damping``: a linear dashpot between clamp and eyes, in parallel with the spring, F = c v.
"""

from dataclasses import dataclass, replace

from .contact import Friction


@dataclass(frozen=True)
class Param:
    """One parameter of an effect: name, unit, default bounds [lo, hi], finite-difference step."""

    name: str
    unit: str
    lo: float
    hi: float
    step: float
    doc: str = ""


@dataclass(frozen=True)
class Effect:
    name: str
    doc: str
    params: tuple
    geometry: bool = False      # changes the mesh: every value needs its own preload


@dataclass(frozen=True)
class Variant:
    """What a forward run takes: interleaf friction, spring clearance (m), parallel dashpot c (N s/m)."""

    friction: Friction
    clearance: float = 0.0
    dashpot: float = 0.0


FRICTION_LAWS = ("interleaf_friction", "static_kinetic_friction")     # one replaces the other in a model

EFFECTS = {e.name: e for e in (
    Effect("interleaf_friction", "Coulomb friction between the leaves, constant mu (mu_s = mu_k)",
           (Param("mu", "-", 0.0, 1.0, 0.02, "friction coefficient"),)),
    Effect("static_kinetic_friction", "eq. (2): mu = mu_k + (mu_s - mu_k) exp(-gamma v), mu_s != mu_k",
           (Param("mu_s", "-", 0.0, 1.0, 0.03, "static coefficient"),
            Param("mu_k", "-", 0.0, 1.0, 0.03, "kinetic coefficient"),
            Param("gamma", "s/m", 0.0, 200.0, 10.0, "decay with the sliding speed"))),
    Effect("leaf_clearance", "gaps between the leaves: lower leaves' tips lowered, touching only when loaded",
           (Param("clearance", "m", 0.0, 0.005, 1e-4, "Spring.clearance"),), geometry=True),
    Effect("viscous_damping", "linear viscous dashpot in parallel with the spring, F = c v",
           (Param("c", "N s/m", 0.0, 1e6, 1.0, "dashpot coefficient"),)),
)}


def effect(name):
    """The Effect called ``name``; an unknown name lists the known ones."""
    if name not in EFFECTS:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
    return EFFECTS[name]


def default_bounds(name, spring):
    """Default bounds {param: (lo, hi)}; the clearance stays below 90 % of the smallest lower-leaf arc height
    (``Spring`` refuses a clearance above it)."""
    out = {p.name: (p.lo, p.hi) for p in effect(name).params}
    if name == "leaf_clearance" and len(spring.leaves) > 1:
        out["clearance"] = (0.0, min(out["clearance"][1], 0.9 * min(l.arc_height for l in spring.leaves[1:])))
    return out


def baseline_values(name, base):
    """The effect's parameters as the baseline Variant has them (the effect 'off')."""
    f = base.friction
    return {"interleaf_friction": {"mu": f.mu_k},
            "static_kinetic_friction": {"mu_s": f.mu_s, "mu_k": f.mu_k, "gamma": f.gamma},
            "leaf_clearance": {"clearance": base.clearance},
            "viscous_damping": {"c": base.dashpot}}[effect(name).name]


def apply(name, values, base):
    """The baseline Variant with effect ``name`` switched on at ``values`` {param: value}."""
    want = {p.name for p in effect(name).params}
    if set(values) != want:
        raise ValueError(f"effect {name!r} takes parameters {', '.join(sorted(want))}, got {', '.join(sorted(values))}")
    v = {k: float(x) for k, x in values.items()}
    if name == "interleaf_friction":
        return replace(base, friction=Friction(v["mu"], v["mu"], 0.0, name="interleaf_friction"))
    if name == "static_kinetic_friction":
        return replace(base, friction=Friction(v["mu_s"], v["mu_k"], v["gamma"], name="static_kinetic_friction"))
    if name == "leaf_clearance":
        return replace(base, clearance=v["clearance"])
    return replace(base, dashpot=v["c"])


def start_values(name, optimum):
    """Where a calibration of effect ``name`` starts from a previous optimum {effect: {param: value}}: its own
    values, or for static/kinetic friction the constant-mu optimum (mu_s = mu_k = mu; gamma from the design)."""
    if name in optimum:
        return optimum[name]
    if name == "static_kinetic_friction" and "interleaf_friction" in optimum:
        mu = optimum["interleaf_friction"]["mu"]
        return {"mu_s": mu, "mu_k": mu}
    return {}


def unidentifiable(name, bounds):
    """Why bounds {param: (lo, hi)} leave a parameter of effect ``name`` without effect, else None: the decay
    gamma of eq. (2) acts only through mu_s - mu_k."""
    if name == "static_kinetic_friction" and bounds["gamma"][0] < bounds["gamma"][1]:
        (s_lo, s_hi), (k_lo, k_hi) = bounds["mu_s"], bounds["mu_k"]
        if s_lo == s_hi == k_lo == k_hi:
            return (f"mu_s and mu_k fixed at {s_lo:g} (mu_s = mu_k) leave gamma without effect (eq. (2): "
                    f"mu = mu_k + (mu_s - mu_k) exp(-gamma v))")
    return None


def dashpot_force(c, velocity):
    """Linear viscous dashpot in parallel with the spring (Kelvin-Voigt element): F = c v."""
    return c * velocity
