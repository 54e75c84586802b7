"""ISO 2631-1 weighting and the comfort metrics against tables and closed forms."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.io import write_csv
from taichi_leaf.ride import comfort

WK_TABLE = "iso2631_wk_table3.csv"
DATA = Path(__file__).resolve().parent / "data"
SHARED_REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"


def sine(amplitude, f, fs, duration):
    t = np.arange(int(round(duration * fs))) / fs
    return t, amplitude * np.sin(2 * np.pi * f * t)


def wk_table():
    path = DATA / WK_TABLE if (DATA / WK_TABLE).is_file() else SHARED_REFERENCE / WK_TABLE
    return np.loadtxt(path, delimiter=",", skiprows=1)


def test_wk_matches_iso2631_table3():
    f, factor = wk_table().T
    gain = np.abs(comfort.weighting_response(f, "k"))
    np.testing.assert_allclose(gain, factor, rtol=5e-3)


def test_wk_table_copy_matches_shared_reference():
    shared = SHARED_REFERENCE / WK_TABLE
    if not shared.is_file():
        pytest.skip(f"no shared reference at {shared}")
    assert (DATA / WK_TABLE).read_text() == shared.read_text()


def test_wd_is_flat_below_2hz_and_velocity_like_above():
    # Wd: unity near 1 Hz, a-v transition at 2 Hz, so about 2/f well above it.
    assert abs(comfort.weighting_response(1.0, "d")) == pytest.approx(1.0, abs=0.03)
    assert abs(comfort.weighting_response(16.0, "d")) == pytest.approx(2.0 / 16.0, rel=0.02)


def test_weighting_is_zero_at_dc_and_rejects_unknown_kind():
    assert comfort.weighting_response(0.0, "k") == 0
    with pytest.raises(ValueError, match="kind 'x' unknown.*k, d"):
        comfort.weighting_response(1.0, "x")


@pytest.mark.parametrize("f, fs", [(5.0, 1000.0), (63.0, 200.0)])
def test_weighted_rms_of_sinusoid_exact_at_any_fs(f, fs):
    # Frequency-domain weighting keeps the analogue gain even at 63 Hz with fs = 200 Hz.
    _, a = sine(2.0, f, fs, 10.0)
    expected = 2.0 / math.sqrt(2) * abs(comfort.weighting_response(f, "k"))
    assert comfort.weighted_rms(a, fs) == pytest.approx(expected, rel=1e-9)


def test_a8_of_sinusoid_by_hand_and_sqrt_exposure_scaling():
    amplitude, f, fs = 1.5, 4.0, 500.0
    t, a = sine(amplitude, f, fs, 20.0)
    a_w = amplitude / math.sqrt(2) * abs(comfort.weighting_response(f, "k"))
    m8 = comfort.comfort_metrics(t, acc_seat=a)
    m2 = comfort.comfort_metrics(t, acc_seat=a, exposure_h=2.0)
    assert m8["a_w_seat_m_s2"] == pytest.approx(a_w, rel=1e-9)
    assert m8["A8_m_s2"] == pytest.approx(a_w, rel=1e-9)
    assert m2["A8_m_s2"] == pytest.approx(a_w * math.sqrt(2.0 / 8.0), rel=1e-9)
    assert m8["T_allowed_h"]["ELV_EU"] == pytest.approx(8.0 * (1.15 / a_w) ** 2, rel=1e-9)
    assert m8["A8_exceeds"] == {"EAV": a_w > 0.5, "ELV_paper": a_w > 0.8, "ELV_EU": a_w > 1.15}


def test_daily_exposure_sums_activities():
    # Paper eq. (6): 1.0 m/s^2 for 2 h plus 0.5 m/s^2 for 4 h.
    assert comfort.daily_exposure([1.0, 0.5], [2.0, 4.0]) == pytest.approx(
        math.sqrt((1.0 * 2 + 0.25 * 4) / 8))


def test_vdv_of_sinusoid_closed_form():
    # integral of (A sin)^4 over whole periods = 3/8 A^4 T
    amplitude, f, fs, duration = 2.0, 3.0, 1000.0, 10.0
    _, a = sine(amplitude, f, fs, duration)
    assert comfort.vdv(a, fs) == pytest.approx(amplitude * (3 * duration / 8) ** 0.25, rel=1e-9)
    assert comfort.daily_vdv(1.0, 3600.0, exposure_h=16.0) == pytest.approx(16 ** 0.25)


def test_third_octave_sinusoid_lands_in_its_band():
    t, a = sine(1.0, 5.0, 500.0, 20.0)
    nominal, band_rms = comfort.third_octave_rms(a, 500.0)
    assert nominal[0] == 0.5 and nominal[-1] == 80.0 and len(nominal) == 23
    assert 6.3 in nominal and 3.15 in nominal and 31.5 in nominal
    k = list(nominal).index(5.0)
    assert band_rms[k] == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert np.all(np.delete(band_rms, k) < 1e-9)


def test_third_octave_parseval_on_band_limited_noise():
    fs, n = 400.0, 16000
    f = np.fft.rfftfreq(n, 1 / fs)
    rng = np.random.default_rng(1)
    spectrum = (rng.normal(size=f.size) + 1j * rng.normal(size=f.size)) * ((f > 0.5) & (f < 85))
    a = np.fft.irfft(spectrum, n)
    _, band_rms = comfort.third_octave_rms(a, fs)
    assert np.sum(band_rms ** 2) == pytest.approx(np.mean(a ** 2), rel=0.01)


def test_third_octave_rejects_low_fs_and_short_records():
    with pytest.raises(ValueError, match="fs = 150.0 Hz too low for the 80 Hz band"):
        comfort.third_octave_rms(np.zeros(3000), 150.0)
    with pytest.raises(ValueError, match="too short for the 0.5 Hz band"):
        comfort.third_octave_rms(np.zeros(2000), 1000.0)


def test_fdp_boundary_shape():
    fdp = comfort.fdp_boundary_8h([0.5, 1.0, 4.0, 8.0, 16.0])
    assert math.isnan(fdp[0])
    np.testing.assert_allclose(fdp[1:], [0.63, 0.315, 0.315, 0.63])
    np.testing.assert_allclose(comfort.exposure_limit_8h(6.3), 0.63)


def test_transmissibility_and_isolation_efficiency_both_conventions():
    rng = np.random.default_rng(2)
    t = np.arange(20000) / 1000.0
    axle = rng.normal(size=t.size)
    m = comfort.comfort_metrics(t, acc_axle=axle, acc_body=0.415 * axle)
    assert m["T_ratio"] == pytest.approx(0.415)
    assert m["T_percent"] == pytest.approx(41.5)
    assert m["E_dB"] == pytest.approx(20 * math.log10(1 / 0.415))
    assert m["E_dB"] == pytest.approx(7.6, abs=0.05)
    assert m["E_dB_paper_convention"] == pytest.approx(-32.4, abs=0.05)  # paper Table 5


def test_crest_factor_flags_impulsive_signal():
    fs = 1000.0
    t, a = sine(0.1, 5.0, fs, 20.0)
    smooth = comfort.comfort_metrics(t, acc_seat=a)
    assert smooth["crest_factor_seat"] == pytest.approx(math.sqrt(2), rel=1e-3)
    assert smooth["crest_factor_above_9"] is False
    shock = a.copy()
    shock[10000:10010] += 20.0  # a 10 ms bump
    assert comfort.comfort_metrics(t, acc_seat=shock)["crest_factor_above_9"] is True


def test_metrics_list_skipped_keys_and_are_strict_json():
    t, a = sine(1.0, 5.0, 500.0, 20.0)
    m = comfort.comfort_metrics(t, acc_axle=a)
    assert m["channels"] == ["axle"]
    assert "A8_m_s2" not in m and m["skipped"]["A8_m_s2"] == "needs acc_seat"
    assert m["skipped"]["T_ratio"] == "needs acc_axle and acc_body"
    assert len(m["third_octave"]["axle_rms_m_s2"]) == 23
    assert m["third_octave"]["fdp_8h_m_s2"][0] is None  # the 1978 curve starts at 1 Hz
    full = comfort.comfort_metrics(t, acc_axle=a, acc_body=a, acc_seat=0 * a)
    assert set(full) == {"fs_hz", "duration_s", "exposure_h", "channels", "skipped",
                         "rms_axle_m_s2", "rms_body_m_s2", "rms_seat_m_s2", "third_octave",
                         *comfort.SEAT_KEYS, *comfort.TRANSMISSION_KEYS}
    assert full["skipped"] == {}
    assert set(m["skipped"]) == {*comfort.SEAT_KEYS, *comfort.TRANSMISSION_KEYS}
    assert full["T_allowed_h"]["EAV"] is None  # no vibration: no time limit
    json.dumps(m, allow_nan=False)
    json.dumps(full, allow_nan=False)
    short = comfort.comfort_metrics(t[:1000], acc_seat=a[:1000])
    assert "too short" in short["skipped"]["third_octave_below_hz"]   # 2 s: the 2 Hz band needs 2.2 s
    assert short["third_octave"]["centre_hz"][0] == 2.5
    json.dumps(short, allow_nan=False)


def test_metrics_reject_bad_input():
    t, a = sine(1.0, 5.0, 500.0, 2.0)
    with pytest.raises(ValueError, match="at least one of acc_axle"):
        comfort.comfort_metrics(t)
    with pytest.raises(ValueError, match="exposure_h must be > 0"):
        comfort.comfort_metrics(t, acc_seat=a, exposure_h=0)
    with pytest.raises(ValueError, match="acc_body has shape"):
        comfort.comfort_metrics(t, acc_body=a[:-1])
    bad = a.copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match="acc_seat is nan at index 7"):
        comfort.comfort_metrics(t, acc_seat=bad)
    with pytest.raises(ValueError, match="not increasing at time_s"):
        comfort.comfort_metrics(t[::-1], acc_seat=a)


def test_signals_csv_round_trip(tmp_path):
    t, a = sine(1.0, 5.0, 500.0, 2.0)
    path = write_csv(tmp_path / "s.csv", {"time_s": t, "acc_seat": a, "other": a})
    signals = comfort.read_signals_csv(path)
    assert list(signals) == ["time_s", "acc_seat"]
    np.testing.assert_allclose(signals["acc_seat"], a, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("body, message", [
    ("acc_seat\n1\n2\n", "missing column.*time_s; found acc_seat"),
    ("time_s,x\n0,1\n1,2\n", "no acceleration column"),
    ("time_s,acc_seat\n0,1\n0.1,2\n0.1,3\n", "not increasing at line 4 of"),
    ("time_s,acc_seat\n0,1\n0.1,2\n0.3,3\n0.4,3\n", "not uniformly sampled at line 4 of"),
    ("# comment\ntime_s,acc_body\n0,1\n0.1,nan\n0.2,3\n", "acc_body is nan at line 4 of"),
    ("time_s,acc_seat\n0,1\n0.1,abc\n", "could not convert"),
])
def test_signals_csv_errors_name_file_and_line(tmp_path, body, message):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(ValueError, match=message) as err:
        comfort.read_signals_csv(path)
    assert "bad.csv" in str(err.value)


def test_short_record_gives_the_bands_it_resolves_and_says_which_are_left_out():
    """A 5 s record resolves one-third octaves from 1 Hz (a band needs 1 / its width: 0.8 Hz band 5.4 s)."""
    fs = 1000.0
    t = np.arange(int(5 * fs)) / fs
    m = comfort.comfort_metrics(t, acc_seat=np.sin(2 * np.pi * 4.0 * t))
    assert m["third_octave"]["centre_hz"][0] == 1.0
    assert "below 1 Hz" in m["skipped"]["third_octave_below_hz"]
    band = m["third_octave"]["centre_hz"].index(4.0)
    assert m["third_octave"]["seat_rms_m_s2"][band] == pytest.approx(1 / np.sqrt(2), rel=1e-3)


def test_implausible_records_are_refused_naming_the_value():
    t, a = sine(1.0, 5.0, 500.0, 20.0)
    with pytest.raises(ValueError, match=r"sampling rate 0.5 Hz.*fs >= 160 Hz \(2 x 80 Hz\); is time_s in seconds"):
        comfort.comfort_metrics(t * 1000, acc_seat=a)                       # time in ms
    with pytest.raises(ValueError, match="record of 0.25 s: the metrics need at least 0.5 s"):
        comfort.comfort_metrics(t[:125], acc_seat=a[:125])
    short = comfort.comfort_metrics(t[:750], acc_seat=a[:750])
    assert "content below 0.67 Hz" in short["skipped"]["band_below_hz"]
