"""Readers on good files and on each bad-input case of raw-formats.md (clear message, no crash)."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from pipeline.io import RawFormatError, calibrate, read_ads, read_c1, read_calibration
from tests.conftest import ADS_HEADER, C1_HEADER

GOOD_ADS_DATA = "2211 2049 2048 1873\n2210 2048 2048 1873\n0 4095 2048 1874\n"
N_HEADER = ADS_HEADER.count("\n")  # data starts on line N_HEADER + 1


def write(path, text, crlf=False, gz=False):
    data = text.replace("\n", "\r\n") if crlf else text
    payload = data.encode()
    if gz:
        path = path.with_name(path.name + ".gz")
        payload = gzip.compress(payload)
    path.write_bytes(payload)
    return path


# --- ADS --------------------------------------------------------------------------------------


def test_ads_counts_to_volts_and_time_axis(tmp_path):
    rec = read_ads(write(tmp_path / "a.ads", ADS_HEADER + GOOD_ADS_DATA))
    assert rec.channels == ["torque", "current", "voltage", "angle"]
    # volts = lo + count*(hi-lo)/2**bits (raw-formats §2), by hand:
    assert rec.data["torque"].iloc[0] == pytest.approx(-10 + 2211 * 20 / 4096)
    assert rec.data["current"].iloc[2] == pytest.approx(-10 + 4095 * 20 / 4096)
    assert rec.data["torque"].iloc[2] == -10.0
    np.testing.assert_allclose(rec.time_s, [12.5, 12.501, 12.502])
    assert rec.rate_hz == 1000 and rec.meta["subject"] == "S01"
    assert rec.saturated_samples() == {"torque": 1, "current": 1, "voltage": 0, "angle": 0}


@pytest.mark.parametrize("crlf,gz,trailing", [(True, False, ""), (False, True, ""),
                                              (True, True, "\n\n"), (False, False, "\n\n\n")])
def test_ads_accepts_crlf_gzip_and_trailing_blank_lines(tmp_path, crlf, gz, trailing):
    rec = read_ads(write(tmp_path / "a.ads", ADS_HEADER + GOOD_ADS_DATA + trailing, crlf, gz))
    assert rec.n_samples == 3
    assert rec.data["angle"].iloc[2] == pytest.approx(-10 + 1874 * 20 / 4096)


def test_ads_header_keys_in_any_order_tabs_and_unknown_keys(tmp_path):
    lines = ADS_HEADER.strip().split("\n")
    shuffled = [lines[0]] + lines[1:][::-1] + ["; operator: RW"]
    text = "\n".join(shuffled) + "\n" + GOOD_ADS_DATA.replace(" ", "\t")
    rec = read_ads(write(tmp_path / "a.ads", text))
    assert rec.meta["operator"] == "RW"
    assert rec.data.shape == (3, 4)


def test_ads_missing_time0_means_zero(tmp_path):
    text = ADS_HEADER.replace("; time0_s: 12.5\n", "") + GOOD_ADS_DATA
    assert read_ads(write(tmp_path / "a.ads", text)).time_s[0] == 0.0


@pytest.mark.parametrize("data,line,fragment", [
    ("2211 2049 2048 1873\n2210 2048 2048\n", 2, "has 3 values where 4 were expected"),
    ("2211 2049 2048 1873\n2210 2048 20", 2, "truncated"),
    ("2211 2049 2048 1873\n2210 2048 2048 18.5\n", 2, "'18.5' is not an integer count"),
    ("2211 2049 2048 1873\n2210 abc 2048 1873\n", 2, "'abc' is not an integer count"),
    ("2211 2049 2048 1873\n2210 4096 2048 1873\n", 2, "outside the allowed range 0..4095"),
    ("2211 -1 2048 1873\n", 1, "outside the allowed range 0..4095"),
    ("2211 2049 2048 1873 7\n", 1, "has 5 values where 4 were expected"),
])
def test_ads_bad_lines_name_file_and_line(tmp_path, data, line, fragment):
    path = write(tmp_path / "bad.ads", ADS_HEADER + data)
    with pytest.raises(RawFormatError) as err:
        read_ads(path)
    assert err.value.line == N_HEADER + line
    assert f"bad.ads, line {N_HEADER + line}" in str(err.value)
    assert fragment in str(err.value)


def test_ads_bad_line_found_inside_gzip_with_crlf(tmp_path):
    data = "".join(f"{i % 4096} 2048 2048 1873\n" for i in range(5000)) + "1 2 3\n"
    path = write(tmp_path / "big.ads", ADS_HEADER + data, crlf=True, gz=True)
    with pytest.raises(RawFormatError, match=rf"line {N_HEADER + 5001}: has 3 values"):
        read_ads(path)


@pytest.mark.parametrize("text,fragment", [
    ("", "the file is empty"),
    ("\n\n", "the file is empty"),
    (ADS_HEADER, "no data lines after the header"),
    (ADS_HEADER.replace("; rate_hz: 1000\n", "") + GOOD_ADS_DATA, "required key(s) rate_hz"),
    (ADS_HEADER.replace("; adc_bits: 12", "; adc_bits: twelve") + GOOD_ADS_DATA, "adc_bits"),
    (ADS_HEADER.replace("-10 10", "10 -10") + GOOD_ADS_DATA, "adc_range_v"),
    (ADS_HEADER.replace("angle\n", "torque\n") + GOOD_ADS_DATA, "each channel once"),
])
def test_ads_bad_files(tmp_path, text, fragment):
    path = write(tmp_path / "bad.ads", text)
    with pytest.raises(RawFormatError) as err:
        read_ads(path)
    assert fragment in str(err.value) and "bad.ads" in str(err.value)


def test_ads_corrupt_gzip(tmp_path):
    path = tmp_path / "x.ads.gz"
    path.write_bytes(b"\x1f\x8b\x08\x00garbage")
    with pytest.raises(RawFormatError, match="not a valid gzip file"):
        read_ads(path)


def test_ads_missing_file(tmp_path):
    with pytest.raises(RawFormatError, match="cannot be read"):
        read_ads(tmp_path / "nope.ads")


# --- Computer 1 log ---------------------------------------------------------------------------

GOOD_C1 = "1031.8\t812\t409\t377\t0\t0\t0\n1047.9\t841\t409\t381\t1\t0\t0\n1070.0\t880\t410\t380\t1\t0\t0\n"
C1_FIRST = C1_HEADER.count("\n") + 1


def test_c1_good(tmp_path):
    rec = read_c1(write(tmp_path / "t.c1.txt", C1_HEADER + GOOD_C1, crlf=True, gz=True))
    np.testing.assert_allclose(rec.time_s, [1.0318, 1.0479, 1.0700])
    assert rec.channels == ["crank", "velocity", "motor_current", "stim_q", "stim_h", "stim_g"]
    assert rec.data["crank"].tolist() == [812, 841, 880]
    assert rec.meta == {"subject": "S01", "trial": "17"}


@pytest.mark.parametrize("data,row,fragment", [
    ("1031.8\t812\t409\t377\t0\t0\t0\n1020.0\t841\t409\t381\t1\t0\t0\n", 2,
     "time_ms goes backwards (1031.8 → 1020 ms)"),
    ("1031.8\t812\t409\t377\t0\t0\t0\n1047.9\t841\t409\n", 2, "has 3 values where 7"),
    ("1031.8\t812\t409\t377\t0\t0\t0\n1047.9\t84.1\t409\t381\t1\t0\t0\n", 2,
     "'84.1' is not an integer count"),
    ("1031.8\t812\t409\t377\t0\t0\t0\nx\t841\t409\t381\t1\t0\t0\n", 2, "'x' is not a number"),
    ("1031.8\t812\t409\t377\t3\t0\t0\n", 1, "stim_q': 3 is outside the allowed range 0..1"),
])
def test_c1_bad_lines(tmp_path, data, row, fragment):
    path = write(tmp_path / "t.c1.txt", C1_HEADER + data)
    with pytest.raises(RawFormatError) as err:
        read_c1(path)
    assert err.value.line == C1_FIRST + row - 1
    assert fragment in str(err.value)


def test_c1_missing_column_and_empty(tmp_path):
    path = write(tmp_path / "t.c1.txt", C1_HEADER.replace("\tstim_g", "") + "1\t2\t3\t4\t0\t0\n")
    with pytest.raises(RawFormatError, match="lacks stim_g"):
        read_c1(path)
    with pytest.raises(RawFormatError, match="no packets"):
        read_c1(write(tmp_path / "e.c1.txt", C1_HEADER))
    with pytest.raises(RawFormatError, match="empty"):
        read_c1(write(tmp_path / "z.c1.txt", ""))


# --- calibration ------------------------------------------------------------------------------

CAL = ("channel,known,reading\ntorque,0,0.012\ntorque,20.4,1.034\ntorque,40.8,2.051\n"
       "angle,0,-3.921\nangle,90,0.622\ncurrent,0,0.000\ncurrent,100,2.000\n"
       "anatomical,60,-0.891\n")


def test_calibration_fit_matches_hand_least_squares(tmp_path):
    cal = read_calibration(write(tmp_path / "c.csv", CAL, crlf=True))
    x = np.array([0.012, 1.034, 2.051])
    y = np.array([0, 20.4, 40.8])
    slope = ((x - x.mean()) * (y - y.mean())).sum() / ((x - x.mean()) ** 2).sum()
    fit = cal.fits["torque"]
    assert fit.slope == pytest.approx(slope)
    assert fit.intercept == pytest.approx(y.mean() - slope * x.mean())
    resid = y - (slope * x + fit.intercept)
    assert fit.r_squared == pytest.approx(1 - (resid**2).sum() / ((y - y.mean()) ** 2).sum())
    assert cal.fits["angle"].r_squared == pytest.approx(1.0)  # two points: exact line
    assert cal.anatomical == (60.0, -0.891)


def test_calibrate_applies_lines_and_anatomical_offset(tmp_path):
    cal = read_calibration(write(tmp_path / "c.csv", CAL))
    rec = calibrate(read_ads(write(tmp_path / "a.ads", ADS_HEADER + GOOD_ADS_DATA)), cal)
    volts = -10 + 1873 * 20 / 4096
    slope = 90 / (0.622 + 3.921)
    # anatomical = calibrated − calibrated(anatomical reading) + 60 (raw-formats §3)
    assert rec.data["angle"].iloc[0] == pytest.approx(slope * (volts + 0.891) + 60)
    assert rec.data["current"].iloc[0] == pytest.approx(50 * (-10 + 2049 * 20 / 4096))
    assert rec.units["torque"] == "N·m" and rec.units["voltage"] == "V"
    assert set(rec.fits) == {"torque", "angle", "current"}


@pytest.mark.parametrize("text,line,fragment", [
    ("channel,known\ntorque,0\n", 1, "missing column(s) reading"),
    ("channel,known,reading\ntorque,0,0.1\ntorque,x,0.2\n", 3, "'x' is not a number"),
    ("channel,known,reading\ntorque,0,0.1\n", 2, "at least two rows"),
    ("channel,known,reading\ntorque,0,0.1\ntorque,1,0.1\n", 2, "different readings"),
    ("channel,known,reading\nangle,0,1\nangle,9,2\nanatomical,60,1\nanatomical,60,2\n", 5,
     "exactly one 'anatomical' row"),
    ("channel,known,reading\ntorque,0,0.1\ntorque,1,0.2\nanatomical,60,1\n", 4,
     "needs the 'angle' channel calibrated too"),
])
def test_calibration_bad(tmp_path, text, line, fragment):
    with pytest.raises(RawFormatError) as err:
        read_calibration(write(tmp_path / "c.csv", text))
    assert err.value.line == line and fragment in str(err.value)
