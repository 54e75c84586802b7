"""Linear model of the paper's plane front suspension (paper Fig. 3, Table 3).

Pure numpy/scipy: no Taichi here. Three vertical degrees of freedom z = (axle, body, seat),
up positive, measured from static equilibrium; the road elevation z_r drives the axle through
the tyre (k_t, c_t). The leaf spring is a linear spring of rate spring_rate (no friction, no
hysteresis) in parallel with the damper c between axle and body; the seat with driver sits on
the body through k_s, c_s. It gives a quick preview and a reference for the FE spring.
"""

from dataclasses import dataclass

import numpy as np
from scipy import integrate, linalg, signal

from .comfort import sampling_rate, weighting_response
from .road import OMEGA_MAX, OMEGA_MIN, Road, psd_temporal

GRAVITY = 9.81  # m/s^2
DEFAULT_SPRING_RATE = 212e3  # N/m: stepped frictionless 7-leaf stack (reference README)
DOFS = ("axle", "body", "seat")


@dataclass(frozen=True)
class Vehicle:
    """Paper Table 3 parameters (SI), plus the share of the leaf-spring mass moving with the axle."""

    body_mass: float = 1500.0
    axle_mass_with_wheels: float = 310.0
    spring_mass: float = 58.3
    seat_and_driver_mass: float = 100.0
    tyre_radial_stiffness_kt: float = 764000.0
    tyre_damping_ct: float = 1960.0
    suspension_damping_c: float = 7500.0
    seat_stiffness_ks: float = 10000.0
    seat_damping_cs: float = 800.0
    # Assumption, not in the paper: the spring centre moves with the axle, its eyes with the body.
    spring_mass_unsprung_fraction: float = 0.5

    def __post_init__(self):
        for name in ("body_mass", "axle_mass_with_wheels", "seat_and_driver_mass",
                     "tyre_radial_stiffness_kt", "seat_stiffness_ks"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        # A massless spring is a valid idealisation, so spring_mass may be 0.
        for name in ("spring_mass", "tyre_damping_ct", "suspension_damping_c", "seat_damping_cs"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.spring_mass_unsprung_fraction <= 1:
            raise ValueError(f"spring_mass_unsprung_fraction must be in [0, 1], got "
                             f"{self.spring_mass_unsprung_fraction!r}")

    @property
    def unsprung_mass(self):
        """Axle with wheels plus the unsprung share of the spring, kg."""
        return self.axle_mass_with_wheels + self.spring_mass_unsprung_fraction * self.spring_mass

    @property
    def sprung_body_mass(self):
        """Body plus the sprung share of the spring, kg (the seat is separate)."""
        return self.body_mass + (1.0 - self.spring_mass_unsprung_fraction) * self.spring_mass


def _checked_rate(spring_rate):
    if not spring_rate > 0:
        raise ValueError(f"spring_rate must be > 0 N/m, got {spring_rate!r}")
    return float(spring_rate)


def _chain(tyre, suspension, seat):
    """Matrix of three elements in series road-axle-body-seat (stiffness or damping)."""
    return np.array([[tyre + suspension, -suspension, 0.0],
                     [-suspension, suspension + seat, -seat],
                     [0.0, -seat, seat]])


def mass_matrix(vehicle):
    """M = diag(unsprung, body, seat + driver) in kg: paper Fig. 3."""
    return np.diag([vehicle.unsprung_mass, vehicle.sprung_body_mass,
                    vehicle.seat_and_driver_mass])


def stiffness_matrix(vehicle, spring_rate=DEFAULT_SPRING_RATE):
    """K in N/m of tyre k_t, leaf spring, seat k_s: paper Fig. 3."""
    return _chain(vehicle.tyre_radial_stiffness_kt, _checked_rate(spring_rate),
                  vehicle.seat_stiffness_ks)


def damping_matrix(vehicle):
    """C in N s/m of tyre c_t, damper c, seat c_s: paper Fig. 3."""
    return _chain(vehicle.tyre_damping_ct, vehicle.suspension_damping_c, vehicle.seat_damping_cs)


def natural_frequencies_hz(vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE):
    """Undamped natural frequencies in Hz, ascending: det(K - w^2 M) = 0."""
    w2 = linalg.eigh(stiffness_matrix(vehicle, spring_rate), mass_matrix(vehicle),
                     eigvals_only=True)
    return np.sqrt(w2) / (2.0 * np.pi)


def damped_modes(vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE):
    """(natural frequencies |lambda| / 2 pi in Hz, damping ratios -Re lambda / |lambda|), ascending.

    From the eigenvalues lambda of the damped system; every mode must be underdamped.
    """
    lam = np.linalg.eigvals(state_space(vehicle, spring_rate).A)
    upper = lam[lam.imag > 0]
    if len(upper) != len(DOFS):
        raise ValueError("a mode is overdamped (real eigenvalues): damping ratios undefined")
    upper = upper[np.argsort(np.abs(upper))]
    return np.abs(upper) / (2.0 * np.pi), -upper.real / np.abs(upper)


def state_space(vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE):
    """scipy StateSpace: state (z, dz/dt), input (z_r, dz_r/dt), output (z, d2z/dt2), DOFS order."""
    m_inv = np.linalg.inv(mass_matrix(vehicle))
    k, c = stiffness_matrix(vehicle, spring_rate), damping_matrix(vehicle)
    road = np.zeros((3, 2))
    road[0] = vehicle.tyre_radial_stiffness_kt, vehicle.tyre_damping_ct  # tyre force on the axle
    zero, eye = np.zeros((3, 3)), np.eye(3)
    acc_state = np.hstack([-m_inv @ k, -m_inv @ c])
    return signal.StateSpace(np.vstack([np.hstack([zero, eye]), acc_state]),
                             np.vstack([np.zeros((3, 2)), m_inv @ road]),
                             np.vstack([np.hstack([eye, zero]), acc_state]),
                             np.vstack([np.zeros((3, 2)), m_inv @ road]))


def displacement_frf(f, vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE):
    """{dof: Z/Z_r} complex at f Hz: (K + j w C - w^2 M) Z = (k_t + j w c_t) Z_r e_axle."""
    w = 2.0 * np.pi * np.atleast_1d(np.asarray(f, dtype=float))
    k, c, m = stiffness_matrix(vehicle, spring_rate), damping_matrix(vehicle), mass_matrix(vehicle)
    dynamic = k + 1j * w[:, None, None] * c - w[:, None, None] ** 2 * m
    force = np.zeros((len(w), 3, 1), dtype=complex)
    force[:, 0, 0] = vehicle.tyre_radial_stiffness_kt + 1j * w * vehicle.tyre_damping_ct
    z = np.linalg.solve(dynamic, force)[:, :, 0]
    return {dof: z[:, i] for i, dof in enumerate(DOFS)}


def acceleration_frf(f, vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE):
    """{dof: (d2z/dt2)/Z_r} in (m/s^2)/m at f Hz: -w^2 times the displacement FRF."""
    w = 2.0 * np.pi * np.atleast_1d(np.asarray(f, dtype=float))
    return {dof: -w ** 2 * h for dof, h in displacement_frf(f, vehicle, spring_rate).items()}


def simulate(time_s, road_m, vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE,
             road_velocity=None):
    """{z_axle, z_body, z_seat (m), acc_axle, acc_body, acc_seat (m/s^2)} for a road history.

    Exact state-space time integration (scipy.signal.lsim, matrix exponential, inputs linear
    between samples) from rest at the road's initial height, so the start-up transient is in
    the result. road_velocity feeds the tyre damper; without it, np.gradient of road_m is used,
    which needs fs well above the highest road frequency (2 % low at fs / 18).
    """
    fs = sampling_rate(time_s)
    road_m = np.asarray(road_m, dtype=float)
    if road_m.shape != np.shape(time_s):
        raise ValueError(f"road_m has shape {road_m.shape}, time_s has {np.shape(time_s)}")
    if road_velocity is None:
        road_velocity = np.gradient(road_m, 1.0 / fs)
    elif np.shape(road_velocity) != road_m.shape:
        raise ValueError(f"road_velocity has shape {np.shape(road_velocity)}, "
                         f"road_m has {road_m.shape}")
    x0 = np.concatenate([np.full(3, road_m[0]), np.zeros(3)])
    t = np.asarray(time_s, dtype=float)
    _, y, _ = signal.lsim(state_space(vehicle, spring_rate),
                          np.column_stack([road_m, road_velocity]), t - t[0], X0=x0)
    out = {f"z_{dof}": y[:, i] for i, dof in enumerate(DOFS)}
    out.update({f"acc_{dof}": y[:, 3 + i] for i, dof in enumerate(DOFS)})
    return out


def road_response(road=Road(), vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE):
    """{time_s, x_m, road_m, and simulate's histories} of a run over an ISO 8608 Road."""
    time_s, x_m, road_m = road.profile()
    return {"time_s": time_s, "x_m": x_m, "road_m": road_m,
            **simulate(time_s, road_m, vehicle, spring_rate, road.velocity())}


def stationary_rms(road_class, speed, vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE,
                   n_frequencies=4000):
    """{rms_<dof>_m_s2, a_w_seat_m_s2}: sqrt(integral |H|^2 G(f) df) over the ISO 8608 band.

    The spectral (random vibration) counterpart of simulate + comfort_metrics over a long
    run, with the same key names; a_w_seat_m_s2 includes the ISO 2631-1 Wk weighting.
    """
    band_hz = speed * np.array([OMEGA_MIN, OMEGA_MAX]) / (2.0 * np.pi)
    f = np.geomspace(*band_hz, n_frequencies)
    road_psd = psd_temporal(f, road_class, speed)
    acc = acceleration_frf(f, vehicle, spring_rate)
    wk_seat = weighting_response(f, "k") * acc["seat"]
    out = {f"rms_{dof}_m_s2": float(np.sqrt(integrate.trapezoid(np.abs(h) ** 2 * road_psd, f)))
           for dof, h in acc.items()}
    out["a_w_seat_m_s2"] = float(np.sqrt(integrate.trapezoid(np.abs(wk_seat) ** 2 * road_psd, f)))
    return out


def static_deflections(vehicle=Vehicle(), spring_rate=DEFAULT_SPRING_RATE):
    """{tyre_m, leaf_spring_m, seat_suspension_m}: compressions under gravity, from K z = -M g."""
    z = np.linalg.solve(stiffness_matrix(vehicle, spring_rate),
                        -GRAVITY * np.diag(mass_matrix(vehicle)))
    return {"tyre_m": float(-z[0]), "leaf_spring_m": float(z[0] - z[1]),
            "seat_suspension_m": float(z[1] - z[2])}
