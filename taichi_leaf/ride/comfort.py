"""Whole-body vibration of the driver: ISO 2631-1:1997 weighting, A(8), VDV, T, E, bands.

Pure numpy: no Taichi here. Accelerations in m/s^2, time in s, frequency in Hz. Signals are
uniformly sampled vertical accelerations of the axle (Za), body (Zb) and seat (Zs).
"""

import math
from pathlib import Path

import numpy as np

from ..io import read_csv

# ISO 2631-1 Annex A: corner frequencies (Hz) and quality factors of Wk and Wd.
WEIGHTINGS = {
    "k": dict(f1=0.4, f2=100.0, f3=12.5, f4=12.5, Q4=0.63, f5=2.37, Q5=0.91, f6=3.35, Q6=0.91),
    "d": dict(f1=0.4, f2=100.0, f3=2.0, f4=2.0, Q4=0.63),
}
Q_BAND_LIMIT = 1.0 / math.sqrt(2.0)  # Q1 = Q2 of the band-limiting filters

REFERENCE_EXPOSURE_H = 8.0  # T0 of paper eq. (6)
A8_LIMITS = {"EAV": 0.5, "ELV_paper": 0.8, "ELV_EU": 1.15}  # m/s^2: paper; EU 2002/44/EC
VDV_LIMITS = {"EAV": 9.1, "ELV": 21.0}  # m/s^1.75, EU 2002/44/EC
CREST_FACTOR_LIMIT = 9.0  # ISO 2631-1: above it the r.m.s. method is not adequate

# Nominal labels of base-10 one-third-octave centres 10^(n/10) (IEC 61260-1, R10 numbers).
R10_NOMINAL = (1.0, 1.25, 1.6, 2.0, 2.5, 3.15, 4.0, 5.0, 6.3, 8.0)
FDP_8H_FLAT = 0.315  # m/s^2, ISO 2631:1978 8-h fatigue-decreased proficiency, 4..8 Hz

SIGNAL_COLUMNS = ("acc_axle", "acc_body", "acc_seat")
# comfort_metrics keys that need acc_seat, and acc_axle with acc_body.
SEAT_KEYS = ("a_w_seat_m_s2", "A8_m_s2", "A8_limits_m_s2", "A8_exceeds", "T_allowed_h",
             "VDV_run_m_s1_75", "VDV_daily_m_s1_75", "VDV_limits_m_s1_75", "VDV_exceeds",
             "crest_factor_seat", "crest_factor_above_9")
TRANSMISSION_KEYS = ("T_ratio", "T_percent", "E_dB", "E_dB_paper_convention")
RELATIVE_DT_TOLERANCE = 1e-3  # catches gaps and repeats, not float rounding of written times
# ISO 2631-1 weights 0.5 to 80 Hz: a record must sample 80 Hz (Nyquist: fs >= 2 x 80 Hz); a slower
# rate is a time column in other units (ms gives fs / 1000) or data for another purpose.
BAND_HZ = (0.5, 80.0)
MIN_FS_HZ = 2 * BAND_HZ[1]
# One period of 2 Hz, where Wk first weighs half its peak (0.53 against 1.04 at 8 Hz): a shorter record
# misses the main part of the weighted band and gives no metric; one period of the band's 0.5 Hz (2 s)
# resolves all of it, shorter records are noted in 'skipped'.
MIN_RECORD_S = 0.5


# --- ISO 2631-1 frequency weighting -----------------------------------------------------

def _omega(f_hz):
    return 2.0 * math.pi * f_hz


def high_pass(s, f1):
    """Band-limiting high-pass Hh, written s^2/(s^2 + w1 s/Q1 + w1^2) to allow s = 0: ISO 2631-1 Annex A."""
    w1 = _omega(f1)
    return s ** 2 / (s ** 2 + s * w1 / Q_BAND_LIMIT + w1 ** 2)


def low_pass(s, f2):
    """Band-limiting low-pass Hl: ISO 2631-1 Annex A."""
    w2 = _omega(f2)
    return 1.0 / (1.0 + s / (Q_BAND_LIMIT * w2) + (s / w2) ** 2)


def a_v_transition(s, f3, f4, Q4):
    """Acceleration-velocity transition Ht: ISO 2631-1 Annex A."""
    w3, w4 = _omega(f3), _omega(f4)
    return (1.0 + s / w3) / (1.0 + s / (Q4 * w4) + (s / w4) ** 2)


def upward_step(s, f5, Q5, f6, Q6):
    """Upward step Hs: ISO 2631-1 Annex A."""
    w5, w6 = _omega(f5), _omega(f6)
    return ((w5 / w6) ** 2 * (1.0 + s / (Q5 * w5) + (s / w5) ** 2)
            / (1.0 + s / (Q6 * w6) + (s / w6) ** 2))


def weighting_response(f, kind="k"):
    """Complex frequency weighting Wk ('k', vertical) or Wd ('d', horizontal) at f Hz: ISO 2631-1 Annex A."""
    if kind not in WEIGHTINGS:
        raise ValueError(f"kind {kind!r} unknown: choose one of {', '.join(WEIGHTINGS)}")
    p = WEIGHTINGS[kind]
    s = 2j * np.pi * np.asarray(f, dtype=float)
    h = band_limiting_response(f, kind) * a_v_transition(s, p["f3"], p["f4"], p["Q4"])
    if "f5" in p:
        h = h * upward_step(s, p["f5"], p["Q5"], p["f6"], p["Q6"])
    return h


def band_limiting_response(f, kind="k"):
    """The band-limiting part Hh Hl of weighting ``kind`` alone (0.4 to 100 Hz), at f Hz: ISO 2631-1 Annex A."""
    p = WEIGHTINGS[kind]
    s = 2j * np.pi * np.asarray(f, dtype=float)
    return high_pass(s, p["f1"]) * low_pass(s, p["f2"])


def filtered_signal(a, fs, response):
    """``a`` through the analogue frequency response ``response(f)``: rFFT times it, inverse rFFT.

    Exact for the analogue filter at any fs, treating the record as one period (steady
    state), so records should be long against the 0.4 Hz high-pass (a few seconds).
    """
    a = np.asarray(a, dtype=float)
    return np.fft.irfft(np.fft.rfft(a) * response(np.fft.rfftfreq(len(a), 1.0 / fs)), n=len(a))


def weighted_signal(a, fs, kind="k"):
    """Frequency-weighted acceleration (``filtered_signal`` with the weighting): ISO 2631-1 Annex A."""
    return filtered_signal(a, fs, lambda f: weighting_response(f, kind))


def rms(a):
    """Root mean square."""
    return float(np.sqrt(np.mean(np.square(a))))


def weighted_rms(a, fs, kind="k"):
    """Frequency-weighted r.m.s. acceleration a_w: ISO 2631-1."""
    return rms(weighted_signal(a, fs, kind))


# --- exposure -----------------------------------------------------------------------------

def daily_exposure(a_w, exposure_h=REFERENCE_EXPOSURE_H, k=1.0):
    """A(8) = k sqrt(sum a_w,i^2 t_i / T0), T0 = 8 h; a_w and exposure_h may be per activity: paper eq. (6)."""
    a_w, t = np.broadcast_arrays(np.asarray(a_w, float), np.asarray(exposure_h, float))
    if np.any(t < 0):
        raise ValueError(f"exposure_h must be >= 0, got {exposure_h!r}")
    return float(k * np.sqrt(np.sum(a_w ** 2 * t) / REFERENCE_EXPOSURE_H))


def allowed_exposure_h(a_w, limit, k=1.0):
    """Daily time in h until A(8) reaches limit: 8 h (limit / (k a_w))^2 (inf for a_w = 0): EU 2002/44/EC."""
    return math.inf if a_w == 0 else REFERENCE_EXPOSURE_H * (limit / (k * a_w)) ** 2


def vdv(a_w, fs):
    """Vibration dose value (integral a_w^4 dt)^(1/4) in m/s^1.75: ISO 2631-1."""
    return float(np.sum(np.asarray(a_w, float) ** 4) / fs) ** 0.25


def daily_vdv(vdv_run, duration_s, exposure_h=REFERENCE_EXPOSURE_H):
    """VDV of a day made of repeats of a run: VDV_run (T_exp / T_run)^(1/4): ISO 2631-1."""
    return vdv_run * (exposure_h * 3600.0 / duration_s) ** 0.25


def crest_factor(a_w):
    """Peak over r.m.s. of the weighted acceleration (NaN for a zero signal): ISO 2631-1."""
    a_rms = rms(a_w)
    return float(np.max(np.abs(a_w))) / a_rms if a_rms > 0 else math.nan


def transmissibility(acc_body, acc_axle):
    """T = RMS_b / RMS_a of unweighted vertical accelerations (ratio, not %): paper eq. (4)."""
    rms_axle = rms(acc_axle)
    if rms_axle == 0:
        raise ValueError("acc_axle is zero everywhere: T = RMS_b / RMS_a undefined")
    return rms(acc_body) / rms_axle


def isolation_efficiency_db(T):
    """E = 20 log10(1/T) dB: paper eq. (5). T as a ratio is correct; the paper's Table 5 used T in %."""
    if not T > 0:
        raise ValueError(f"T must be > 0, got {T!r}")
    return 20.0 * math.log10(1.0 / T)


# --- one-third-octave bands ---------------------------------------------------------------

def third_octave_bands(f_lo=0.5, f_hi=80.0):
    """(nominal, centre, lower edge, upper edge) of bands f_lo..f_hi: IEC 61260-1 base 10."""
    numbers = np.arange(round(10 * math.log10(f_lo)), round(10 * math.log10(f_hi)) + 1)
    if numbers.size == 0:
        raise ValueError(f"no one-third-octave band between f_lo = {f_lo} and f_hi = {f_hi} Hz")
    centre = 10.0 ** (numbers / 10.0)
    nominal = np.array([R10_NOMINAL[n % 10] * 10.0 ** (n // 10) for n in numbers])
    return nominal, centre, centre * 10 ** -0.05, centre * 10 ** 0.05


def lowest_third_octave(duration_s, f_lo=0.5):
    """Lowest nominal band >= f_lo (Hz) that a record of duration_s resolves: width >= 1 / duration."""
    nominal, _, lower, upper = third_octave_bands(f_lo, 1e4)
    ok = np.nonzero((upper - lower) * duration_s >= 1.0)[0]
    return float(nominal[ok[0]]) if len(ok) else math.inf


def third_octave_rms(a, fs, f_lo=0.5, f_hi=80.0):
    """(nominal centres, band r.m.s.): sqrt of the one-sided periodogram summed over each band: ISO 2631-1, IEC 61260-1.

    Every FFT bin falls in at most one band (edges half-open), so the band mean squares add up
    to the mean square of the content between the outer edges (Parseval).
    """
    a = np.asarray(a, dtype=float)
    nominal, _, lower, upper = third_octave_bands(f_lo, f_hi)
    if not fs / 2 > upper[-1]:
        raise ValueError(f"fs = {fs} Hz too low for the {nominal[-1]:g} Hz band: "
                         f"need fs > {2 * upper[-1]:.1f} Hz")
    duration = len(a) / fs
    narrowest = upper[0] - lower[0]
    if duration < 1.0 / narrowest:
        raise ValueError(f"record of {duration:g} s too short for the {nominal[0]:g} Hz band: "
                         f"need at least {1.0 / narrowest:.1f} s")
    spectrum = np.fft.rfft(a)
    # Mean-square share of each bin; bins other than 0 and Nyquist stand for +-f.
    share = np.abs(spectrum) ** 2 / len(a) ** 2
    share[1:(len(a) + 1) // 2] *= 2.0
    f = np.fft.rfftfreq(len(a), 1.0 / fs)
    band = np.digitize(f, np.append(lower, upper[-1])) - 1  # -1 or len(lower): outside
    inside = (band >= 0) & (band < len(lower))
    mean_square = np.bincount(band[inside], weights=share[inside], minlength=len(lower))
    return nominal, np.sqrt(mean_square)


def fdp_boundary_8h(f):
    """8-h fatigue-decreased-proficiency vertical r.m.s. in m/s^2 (NaN outside 1..80 Hz): ISO 2631:1978."""
    f = np.asarray(f, dtype=float)
    curve = np.where(f < 4.0, FDP_8H_FLAT * np.sqrt(4.0 / f),
                     np.where(f > 8.0, FDP_8H_FLAT * f / 8.0, FDP_8H_FLAT))
    return np.where((f >= 1.0) & (f <= 80.0), curve, np.nan)


def exposure_limit_8h(f):
    """8-h exposure limit = 2 x the fatigue-decreased-proficiency boundary: ISO 2631:1978."""
    return 2.0 * fdp_boundary_8h(f)


# --- signals ------------------------------------------------------------------------------

def sampling_rate(time_s, locate=lambda i: f"time_s[{i}]"):
    """1 / dt of an increasing, uniformly sampled time column; ValueError at the first bad sample.

    locate(i) names sample i in the message (e.g. a CSV line).
    """
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f"time_s needs at least 2 samples in one column, got shape {t.shape}")
    check_finite("time_s", t, locate)
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ValueError(f"time_s not increasing at {locate(i)}: {t[i - 1]:.9g} then {t[i]:.9g}")
    # Against the median step, so a single gap or repeat is the sample reported.
    typical_dt = np.median(dt)
    bad = np.flatnonzero(np.abs(dt - typical_dt) > RELATIVE_DT_TOLERANCE * typical_dt)
    if bad.size:
        i = bad[0] + 1
        raise ValueError(f"time_s not uniformly sampled at {locate(i)}: step {dt[i - 1]:.9g} s, "
                         f"typical step {typical_dt:.9g} s")
    return float((len(t) - 1) / (t[-1] - t[0]))


def check_finite(name, values, locate=lambda i: f"index {i}"):
    """ValueError naming the first NaN or infinite sample of a signal."""
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise ValueError(f"{name} is {values[bad[0]]} at {locate(bad[0])}")


def _data_line_numbers(path):
    """1-based file line number of every data row (after the header) of a CSV."""
    with open(path) as f:
        lines = [k + 1 for k, ln in enumerate(f) if ln.strip() and not ln.startswith("#")]
    return lines[1:]


def read_time_series_csv(path, required=("time_s",), optional=()):
    """{name: array} of the required and present optional columns of a CSV with a uniform time_s.

    Other columns are ignored. Errors name the file and, for bad values, the line.
    """
    path = Path(path)
    columns = read_csv(path)
    missing = [c for c in dict.fromkeys(("time_s", *required)) if c not in columns]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}; "
                         f"found {', '.join(columns) or 'none'}")
    line_of = _data_line_numbers(path)
    locate = lambda i: f"line {line_of[i]} of {path}"  # noqa: E731
    names = [c for c in dict.fromkeys(("time_s", *required, *optional)) if c in columns]
    for name in names:
        check_finite(name, columns[name], locate)
    sampling_rate(columns["time_s"], locate)
    return {name: columns[name] for name in names}


def read_signals_csv(path):
    """{time_s, and those of acc_axle, acc_body, acc_seat present} from a CSV (at least one acc_*)."""
    signals = read_time_series_csv(path, optional=SIGNAL_COLUMNS)
    if len(signals) == 1:
        raise ValueError(f"{path}: no acceleration column; need at least one of "
                         f"{', '.join(SIGNAL_COLUMNS)}")
    return signals


# --- everything at once -------------------------------------------------------------------

def _json_number(x):
    """float, or None where JSON has no number (inf: no limit reached; NaN: undefined)."""
    return float(x) if math.isfinite(x) else None


def comfort_metrics(time_s, acc_axle=None, acc_body=None, acc_seat=None,
                    exposure_h=REFERENCE_EXPOSURE_H):
    """JSON-serialisable dict of whole-body vibration metrics of the given channels.

    exposure_h is the daily exposure time. Keys: fs_hz, duration_s, exposure_h, channels,
    skipped ({key: reason} of every metric left out), rms_<channel>_m_s2 (unweighted); with
    acc_seat the SEAT_KEYS (Wk-weighted; T_allowed_h None = no limit reached); with acc_axle
    and acc_body the TRANSMISSION_KEYS; third_octave {centre_hz, <channel>_rms_m_s2,
    fdp_8h_m_s2, exposure_limit_8h_m_s2} (unweighted band r.m.s.; None outside the curve).
    Units: m/s^2, VDV m/s^1.75, hours, dB.
    """
    fs = sampling_rate(time_s)
    if fs < MIN_FS_HZ:
        raise ValueError(f"sampling rate {fs:.4g} Hz: ISO 2631-1 weights up to {BAND_HZ[1]:g} Hz, so the record "
                         f"needs fs >= {MIN_FS_HZ:g} Hz (2 x {BAND_HZ[1]:g} Hz); is time_s in seconds?")
    if not exposure_h > 0:
        raise ValueError(f"exposure_h must be > 0 hours, got {exposure_h!r}")
    given = {"axle": acc_axle, "body": acc_body, "seat": acc_seat}
    signals = {name: np.asarray(a, dtype=float) for name, a in given.items() if a is not None}
    if not signals:
        raise ValueError("give at least one of acc_axle, acc_body, acc_seat")
    for name, a in signals.items():
        if a.shape != np.shape(time_s):
            raise ValueError(f"acc_{name} has shape {a.shape}, time_s has {np.shape(time_s)}")
        check_finite(f"acc_{name}", a)
    duration_s = len(time_s) / fs
    if duration_s < MIN_RECORD_S:
        raise ValueError(f"record of {duration_s:.3g} s: the metrics need at least {MIN_RECORD_S:g} s (one period "
                         f"of 2 Hz, where Wk reaches half its peak; {1 / BAND_HZ[0]:g} s resolve the whole "
                         f"{BAND_HZ[0]:g} to {BAND_HZ[1]:g} Hz band)")
    out = {"fs_hz": fs, "duration_s": duration_s, "exposure_h": float(exposure_h),
           "channels": list(signals), "skipped": {}}
    if duration_s < 1 / BAND_HZ[0]:
        out["skipped"]["band_below_hz"] = (f"record of {duration_s:.3g} s: the metrics miss the content below "
                                           f"{1 / duration_s:.2g} Hz ({1 / BAND_HZ[0]:g} s resolve the band from "
                                           f"{BAND_HZ[0]:g} Hz)")
    for name, a in signals.items():
        out[f"rms_{name}_m_s2"] = rms(a)

    if "seat" in signals:
        a_w_t = weighted_signal(signals["seat"], fs, "k")
        a_w = rms(a_w_t)
        a8 = daily_exposure(a_w, exposure_h)
        vdv_run = vdv(a_w_t, fs)
        vdv_day = daily_vdv(vdv_run, duration_s, exposure_h)
        cf = crest_factor(a_w_t)
        out.update({
            "a_w_seat_m_s2": a_w,
            "A8_m_s2": a8,
            "A8_limits_m_s2": dict(A8_LIMITS),
            "A8_exceeds": {k: a8 > v for k, v in A8_LIMITS.items()},
            "T_allowed_h": {k: _json_number(allowed_exposure_h(a_w, v))
                            for k, v in A8_LIMITS.items()},
            "VDV_run_m_s1_75": vdv_run,
            "VDV_daily_m_s1_75": vdv_day,
            "VDV_limits_m_s1_75": dict(VDV_LIMITS),
            "VDV_exceeds": {k: vdv_day > v for k, v in VDV_LIMITS.items()},
            "crest_factor_seat": _json_number(cf),
            "crest_factor_above_9": cf > CREST_FACTOR_LIMIT,
        })
    else:
        out["skipped"].update(dict.fromkeys(SEAT_KEYS, "needs acc_seat"))

    if "axle" in signals and "body" in signals:
        T = transmissibility(signals["body"], signals["axle"])
        out.update({"T_ratio": T, "T_percent": 100.0 * T,
                    "E_dB": isolation_efficiency_db(T),
                    "E_dB_paper_convention": isolation_efficiency_db(100.0 * T)})
    else:
        out["skipped"].update(dict.fromkeys(TRANSMISSION_KEYS, "needs acc_axle and acc_body"))

    f_lo = lowest_third_octave(duration_s)
    if f_lo > 0.5:   # a short record resolves only the higher bands: say which are left out
        out["skipped"]["third_octave_below_hz"] = (f"record of {duration_s:g} s too short for the bands "
                                                   f"below {f_lo:g} Hz (a band needs 1 / its width)")
    try:
        if not f_lo < 80.0:
            raise ValueError(f"record of {duration_s:g} s too short for any band up to 80 Hz")
        bands = {name: third_octave_rms(a, fs, f_lo=f_lo) for name, a in signals.items()}
    except ValueError as err:  # fs too low for 80 Hz, or no band left
        out["skipped"]["third_octave"] = str(err)
    else:
        nominal = next(iter(bands.values()))[0]
        out["third_octave"] = {
            "centre_hz": nominal.tolist(),
            **{f"{name}_rms_m_s2": b[1].tolist() for name, b in bands.items()},
            "fdp_8h_m_s2": [_json_number(v) for v in fdp_boundary_8h(nominal)],
            "exposure_limit_8h_m_s2": [_json_number(v) for v in exposure_limit_8h(nominal)],
        }
    return out
