"""ISO 8608 random road profiles (paper section 3.2, eq. (3), Table 4).

Pure numpy: no Taichi here. Elevations in m, distance x in m, angular spatial frequency
Omega in rad/m, spatial frequency n = Omega / (2 pi) in cycles/m.
"""

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from ..io import write_csv
from .comfort import read_time_series_csv

# Gd(Omega0) geometric means of ISO 8608 classes A..H in m^3/rad (paper Table 4 lists A..C).
ROAD_CLASSES = {c: 4.0 ** i * 1e-6 for i, c in enumerate("ABCDEFGH")}
OMEGA0 = 1.0          # rad/m, reference angular spatial frequency
WAVINESS = 2.0        # w
OMEGA_MIN = 0.069     # rad/m, band of the generated profile (paper, after ISO 8608)
OMEGA_MAX = 17.77     # rad/m
ROAD_CSV_COLUMNS = ("time_s", "x_m", "road_m")


def roughness_gd0(road_class):
    """Gd(Omega0) in m^3/rad of a road class: ISO 8608 geometric mean (paper Table 4)."""
    if road_class not in ROAD_CLASSES:
        raise ValueError(f"road_class {road_class!r} unknown: choose one of "
                         f"{', '.join(ROAD_CLASSES)}")
    return ROAD_CLASSES[road_class]


def psd_omega(Omega, road_class):
    """Gd(Omega) = Gd(Omega0) (Omega/Omega0)^-w in m^3/rad: paper eq. (3), ISO 8608."""
    Omega = np.asarray(Omega, dtype=float)
    if np.any(Omega <= 0):
        raise ValueError("Omega must be > 0 rad/m")
    return roughness_gd0(road_class) * (Omega / OMEGA0) ** -WAVINESS


def psd_n(n, road_class):
    """Gd(n) = 2 pi Gd(Omega = 2 pi n) in m^3 (n in cycles/m): ISO 8608."""
    return 2.0 * np.pi * psd_omega(2.0 * np.pi * np.asarray(n, dtype=float), road_class)


def psd_temporal(f, road_class, speed):
    """Road elevation PSD G(f) = Gd(n = f/v) / v in m^2/Hz seen at speed v: ISO 8608."""
    return psd_n(np.asarray(f, dtype=float) / speed, road_class) / speed


def band_variance(road_class, Omega_lo=OMEGA_MIN, Omega_hi=OMEGA_MAX):
    """Integral of Gd(Omega) from Omega_lo to Omega_hi in m^2: paper eq. (3) integrated (w != 1)."""
    Omega_lo, Omega_hi = np.asarray(Omega_lo, float), np.asarray(Omega_hi, float)
    return (roughness_gd0(road_class) * OMEGA0 ** WAVINESS / (WAVINESS - 1.0)
            * (Omega_lo ** (1.0 - WAVINESS) - Omega_hi ** (1.0 - WAVINESS)))


@dataclass(frozen=True)
class Road:
    """A road run: ISO 8608 class, speed [m/s], duration [s], random seed, sampling rate [Hz]."""

    road_class: str = "A"
    speed: float = 20.0
    duration: float = 20.0
    seed: int = 0
    fs: float = 1000.0

    def __post_init__(self):
        roughness_gd0(self.road_class)
        for name in ("speed", "duration", "fs"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        # The band's top spatial frequency must lie below the Nyquist frequency of x = v t.
        fs_min = 2.0 * self.speed * OMEGA_MAX / (2.0 * np.pi)
        if not self.fs > fs_min:
            raise ValueError(f"fs = {self.fs} Hz too low for the ISO 8608 band up to "
                             f"{OMEGA_MAX} rad/m at speed {self.speed} m/s: need fs > "
                             f"{fs_min:.1f} Hz")
        if self.n_samples < 2:
            raise ValueError(f"duration = {self.duration} s gives fewer than 2 samples at "
                             f"fs = {self.fs} Hz")

    @property
    def n_samples(self):
        return int(round(self.duration * self.fs))

    def harmonics(self):
        """(n_i cycles/m, amplitude_i m, phase_i rad) of the harmonic superposition: ISO 8608.

        The harmonics sit at n_i = i / L (L = road length), so the profile does not repeat
        within the run. Each amplitude is sqrt(2 Gd(n_i) dn) with Gd(n_i) dn replaced by the
        exact integral of the PSD over the part of [n_i - dn/2, n_i + dn/2] inside the band,
        so the variance equals the band integral whenever dn / 2 <= n_min, i.e. L >= 46 m.
        """
        m = self.n_samples
        dn = self.fs / (m * self.speed)
        # Skip the mean (i = 0) and the Nyquist bin, whose phase an inverse rFFT discards.
        n = dn * np.arange(1, (m - 1) // 2 + 1)
        lo = np.clip(2.0 * np.pi * (n - dn / 2), OMEGA_MIN, OMEGA_MAX)
        hi = np.clip(2.0 * np.pi * (n + dn / 2), OMEGA_MIN, OMEGA_MAX)
        amplitude = np.sqrt(2.0 * band_variance(self.road_class, lo, hi))
        phase = np.random.default_rng(self.seed).uniform(0.0, 2.0 * np.pi, len(n))
        keep = amplitude > 0
        return n[keep], amplitude[keep], phase[keep]

    def _spectrum(self):
        """rFFT coefficients of the sampled profile: harmonic n_i = i / L sits in bin i."""
        m = self.n_samples
        n, amplitude, phase = self.harmonics()
        bins = np.rint(n * m * self.speed / self.fs).astype(int)
        spectrum = np.zeros(m // 2 + 1, dtype=complex)
        spectrum[bins] = 0.5 * m * amplitude * np.exp(1j * phase)
        return spectrum

    def profile(self):
        """(time_s, x_m, road_m): h(x) = sum_i A_i cos(2 pi n_i x + phi_i), ISO 8608.

        Evaluated by an inverse rFFT, exact on the sample grid because every n_i is a
        multiple of 1 / L.
        """
        time_s = np.arange(self.n_samples) / self.fs
        return time_s, self.speed * time_s, np.fft.irfft(self._spectrum(), n=self.n_samples)

    def velocity(self):
        """Vertical road velocity d(road_m)/dt in m/s at the samples: the harmonic sum differentiated."""
        f = np.fft.rfftfreq(self.n_samples, 1.0 / self.fs)
        return np.fft.irfft(2j * np.pi * f * self._spectrum(), n=self.n_samples)


@dataclass(frozen=True, eq=False)
class MeasuredRoad:
    """A measured road profile road_m (m) at uniform times time_s (s), e.g. a road record's columns, with the
    interface of ``Road`` that ``vehicle.road_run`` uses: ``profile()`` on a grid of ``fs`` from ``start``
    (its time 0; default the first sample), ``duration`` (samples / their rate, as ``Road``), ``road_class``
    'measured'. Between the samples a cubic spline (scipy.interpolate.CubicSpline, not-a-knot; before the
    first sample its extrapolation): the tyre damper sees the profile's slope, which a piecewise-linear table
    would make a staircase at the record's rate."""

    time_s: np.ndarray
    road_m: np.ndarray
    fs: float
    speed: float = None          # m/s, informative
    start: float = None          # s on the record's clock: the profile's time 0
    road_class: str = "measured"
    seed: int = None

    @property
    def duration(self):
        return len(self.time_s) * float(np.median(np.diff(self.time_s)))

    def profile(self):
        """(time_s from ``start``, x_m = speed t (NaN if the speed is unknown), road_m) at ``fs``."""
        t = np.arange(int(round(self.duration * self.fs))) / self.fs
        start = self.time_s[0] if self.start is None else self.start
        z = CubicSpline(self.time_s, self.road_m)(t + start)
        return t, t * (np.nan if self.speed is None else self.speed), z


def road_profile(road_class="A", speed=20.0, duration=20.0, fs=1000.0, seed=0):
    """(time_s, x_m, road_m) of an ISO 8608 random profile; see Road.profile."""
    return Road(road_class, speed, duration, seed, fs).profile()


def write_road_csv(path, time_s, x_m, road_m):
    """Write a road profile as CSV with columns time_s, x_m, road_m."""
    return write_csv(path, dict(zip(ROAD_CSV_COLUMNS, (time_s, x_m, road_m))))


def read_road_csv(path):
    """(time_s, x_m, road_m) from a CSV with those columns; time must increase uniformly."""
    columns = read_time_series_csv(path, required=ROAD_CSV_COLUMNS)
    return tuple(columns[c] for c in ROAD_CSV_COLUMNS)
