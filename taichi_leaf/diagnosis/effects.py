"""Effect library of the diagnosis (``taichi_leaf.diagnosis.diagnose``): physical effects that can be switched on in
the stand or road model, each with its parameters, their bounds and the record kinds it applies to.

A forward run takes a ``Variant``: the interleaf friction law, the spring's leaf clearance, a linear
dashpot in parallel with the spring and, for road records, the vehicle (``linear_model.Vehicle``).
``apply`` switches an effect on over a baseline Variant; ``baseline_values`` reads an effect's parameters
off the baseline (they must lie within the bounds).

* ``interleaf_friction``: Coulomb friction between the leaves, one mu (mu_s = mu_k);
* ``static_kinetic_friction``: mu_s, mu_k and the decay gamma of the paper's eq. (2);
* ``leaf_clearance``: ``Spring.clearance`` (``spring.free_leaves``): the lower leaves' tips lowered, apart
  until the spring is loaded; the only effect that changes the mesh (its own preload per value);
* ``viscous_damping``: a linear dashpot between clamp and eyes, in parallel with the spring, F = c v (on the
  road: between axle and body, where the suspension damper acts too: the two add up, so road diagnoses
  try ``suspension_damping`` only unless [diagnose] candidates names it);
* ``tyre_stiffness`` (road): the tyre's radial stiffness k_t (``Vehicle.tyre_radial_stiffness_kt``);
* ``suspension_damping`` (road): the suspension damper rate c_susp (``Vehicle.suspension_damping_c``).

What a parameter change redoes in a road forward run (``diagnose.RoadModel``): the clearance all three stages
(its own preload and static load), friction, the dashpot and the vehicle's parameters only the road run (stage
3, from the baseline's static load: the record starts mid-drive, its first stick state unknown either way).
"""

from dataclasses import dataclass, replace

from ..fe.contact import Friction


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
    kinds: tuple = ("stand", "road")    # record kinds whose model has it
    vehicle_field: str = None   # the Vehicle field it sets (its one parameter); default bounds x0.5 .. x2
    road_equivalent: str = None  # on road records the same force law as this effect: not a default candidate there
    profile: str = None         # the parameter along whose valley the others trade off (``diagnose.calibration``)


@dataclass(frozen=True)
class Variant:
    """What a forward run takes: interleaf friction, spring clearance (m), parallel dashpot c (N s/m)."""

    friction: Friction
    clearance: float = 0.0
    dashpot: float = 0.0
    vehicle: object = None      # linear_model.Vehicle of a road record's model (None: stand)


FRICTION_LAWS = ("interleaf_friction", "static_kinetic_friction")     # one replaces the other in a model

EFFECTS = {e.name: e for e in (
    Effect("interleaf_friction", "Coulomb friction between the leaves, constant mu (mu_s = mu_k)",
           (Param("mu", "-", 0.0, 1.0, 0.02, "friction coefficient"),)),
    Effect("static_kinetic_friction", "eq. (2): mu = mu_k + (mu_s - mu_k) exp(-gamma v), mu_s != mu_k",
           (Param("mu_s", "-", 0.0, 1.0, 0.03, "static coefficient"),
            Param("mu_k", "-", 0.0, 1.0, 0.03, "kinetic coefficient"),
            Param("gamma", "s/m", 0.0, 200.0, 10.0, "decay with the sliding speed")), profile="gamma"),
    Effect("leaf_clearance", "gaps between the leaves: lower leaves' tips lowered, touching only when loaded",
           (Param("clearance", "m", 0.0, 0.005, 1e-4, "Spring.clearance"),), geometry=True),
    Effect("viscous_damping", "linear viscous dashpot in parallel with the spring, F = c v",
           (Param("c", "N s/m", 0.0, 1e6, 1.0, "dashpot coefficient"),), road_equivalent="suspension_damping"),
    Effect("tyre_stiffness", "the tyre's radial stiffness differs from the vehicle's",
           (Param("k_t", "N/m", 0.0, 0.0, 0.0, "Vehicle.tyre_radial_stiffness_kt"),), kinds=("road",),
           vehicle_field="tyre_radial_stiffness_kt"),
    Effect("suspension_damping", "the suspension damper's rate differs from the vehicle's",
           (Param("c_susp", "N s/m", 0.0, 0.0, 0.0, "Vehicle.suspension_damping_c"),), kinds=("road",),
           vehicle_field="suspension_damping_c"),
)}
VEHICLE_RANGE = (0.5, 2.0)      # default bounds of a vehicle parameter: these multiples of the baseline's


def effect(name):
    """The Effect called ``name``; an unknown name lists the known ones."""
    if name not in EFFECTS:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
    return EFFECTS[name]


def for_kind(kind):
    """The names of the effects a record of ``kind`` can be diagnosed with."""
    return tuple(n for n, e in EFFECTS.items() if kind in e.kinds)


def default_candidates(kind):
    """The effects a diagnosis of ``kind`` records tries when [diagnose] names none: ``for_kind``'s, less
    those that are another one's force law there (road: the dashpot between axle and body is the suspension
    damper, c adds to c_susp; calibrating both would fit one effect twice)."""
    return tuple(n for n in for_kind(kind) if not (kind == "road" and EFFECTS[n].road_equivalent))


def default_bounds(name, spring, base=None):
    """Default bounds {param: (lo, hi)}; the clearance stays below 90 % of the smallest lower-leaf arc height
    (``Spring`` refuses a clearance above it); a vehicle parameter VEHICLE_RANGE x the baseline Variant's."""
    e = effect(name)
    if e.vehicle_field:
        v = getattr(base.vehicle, e.vehicle_field)
        return {e.params[0].name: (VEHICLE_RANGE[0] * v, VEHICLE_RANGE[1] * v)}
    out = {p.name: (p.lo, p.hi) for p in e.params}
    if name == "leaf_clearance" and len(spring.leaves) > 1:
        out["clearance"] = (0.0, min(out["clearance"][1], 0.9 * min(l.arc_height for l in spring.leaves[1:])))
    return out


def baseline_values(name, base):
    """The effect's parameters as the baseline Variant has them (the effect 'off')."""
    f, e = base.friction, effect(name)
    if e.vehicle_field:
        return {e.params[0].name: getattr(base.vehicle, e.vehicle_field)}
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
    field_ = effect(name).vehicle_field
    if field_:
        return replace(base, vehicle=replace(base.vehicle, **{field_: v[effect(name).params[0].name]}))
    if name == "interleaf_friction":
        return replace(base, friction=Friction(v["mu"], v["mu"], 0.0, name="interleaf_friction"))
    if name == "static_kinetic_friction":
        return replace(base, friction=Friction(v["mu_s"], v["mu_k"], v["gamma"], name="static_kinetic_friction"))
    if name == "leaf_clearance":
        return replace(base, clearance=v["clearance"])
    return replace(base, dashpot=v["c"])


def contains(name):
    """The effect that effect ``name`` holds as a special case, or None: static/kinetic friction with mu_s = mu_k
    is constant friction (eq. (2) with mu_s = mu_k)."""
    return "interleaf_friction" if name == "static_kinetic_friction" else None


def start_values(name, optimum):
    """Where a calibration of effect ``name`` starts from a previous optimum {effect: {param: value}}: its own
    values, or those of the effect it contains (``contains``: for static/kinetic friction the constant-mu
    optimum, mu_s = mu_k = mu; gamma from elsewhere)."""
    if name in optimum:
        return optimum[name]
    if contains(name) in optimum:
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
