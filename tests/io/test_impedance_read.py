"""Reading impedance spectra: the package's CSV and potentiostat exports through impedance.py."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from pyactuator.errors import MeasurementError
from pyactuator.io.impedance import ImpedanceRecord, is_impedance_file, read_impedance

F = np.array([1000.0, 100.0, 10.0, 1.0])
Z = np.array([650.0 - 1.0j, 651.0 - 8.0j, 660.0 - 76.0j, 700.0 - 761.0j])


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def csv_text(rows, header="frequency_Hz,z_real_ohm,z_imag_ohm", meta="# sample = s1\n"):
    return meta + header + "\n" + "".join(",".join(str(c) for c in r) + "\n" for r in rows)


def test_csv_round_trip_with_tip_and_units(tmp_path):
    rows = [(f / 1e3, z.real / 1e3, z.imag / 1e3, 2.0, -0.5 if k else "") for k, (f, z) in enumerate(zip(F, Z))]
    rows[0] = rows[0][:3] + ("", "")                    # a missing tip sample: both parts empty
    p = write(tmp_path, "z.csv", csv_text(
        rows, "frequency_kHz,z_real_kohm,z_imag_kohm,tip_per_volt_real_um_V,tip_per_volt_imag_um_V"))
    rec = read_impedance(p)
    assert rec.reader == "csv" and rec.meta == {"sample": "s1"} and rec.source == str(p)
    np.testing.assert_allclose(rec.frequency_Hz, F, rtol=1e-15)
    np.testing.assert_allclose(rec.impedance_ohm, Z, rtol=1e-15)
    assert np.isnan(rec.tip_per_volt_m_V[0])
    np.testing.assert_allclose(rec.tip_per_volt_m_V[1:], 2e-6 - 0.5e-6j, rtol=1e-15)
    assert set(rec.channels()) == {"impedance_ohm", "tip_per_volt_m_V"}
    assert any("frequency_kHz" in c for c in rec.conversions)
    assert is_impedance_file(p)
    assert "4 frequencies, 1 .. 1000 Hz, read as csv" in rec.describe()


def test_foreign_columns_are_ignored_typos_are_not(tmp_path):
    rows = [(f, z.real, z.imag, abs(z)) for f, z in zip(F, Z)]
    rec = read_impedance(write(tmp_path, "z.csv", csv_text(rows, "frequency_Hz,z_real_ohm,z_imag_ohm,modulus")))
    assert rec.ignored == ["modulus"] and "ignored column(s) modulus" in rec.describe()
    with pytest.raises(MeasurementError, match=r"t\.csv:2: column 'z_imag_ohn': unit 'ohn' is not accepted"):
        read_impedance(write(tmp_path, "t.csv", csv_text(rows, "frequency_Hz,z_real_ohm,z_imag_ohn,modulus")))


@pytest.mark.parametrize("rows, header, expected", [
    ([(1.0, 1, -1), (0.0, 1, -1), (2.0, 1, -1)], None, r"z\.csv:4: frequency_Hz = 0\.0: .*> 0 Hz"),
    ([(1.0, 1, -1), (-2.0, 1, -1), (3.0, 1, -1)], None, r"z\.csv:4: frequency_Hz = -2\.0"),
    ([(1.0, 1, -1), (2.0, 1, -1), (1.0, 1, -1)], None, r"z\.csv:5: frequency_Hz = 1\.0 Hz appears twice "
                                                       r"\(first at .*z\.csv:3\)"),
    ([(1.0, 1, -1), (2.0, "nan", -1), (3.0, 1, -1)], None, r"z\.csv:4: column 'z_real_ohm': missing value"),
    ([(1.0, 1, -1), (2.0, "inf", -1), (3.0, 1, -1)], None, r"z\.csv:4: column 'z_real_ohm': 'inf' is not a finite"),
    ([(1.0, 1), (2.0, 1), (3.0, 1)], "frequency_Hz,z_real_ohm", r"z\.csv:2: missing column z_imag_ohm"),
    ([(1.0, 1, -1, 1)] * 3, "frequency_Hz,z_real_ohm,z_imag_ohm,tip_per_volt_real_m_V",
     r"needs its partner 'tip_per_volt_imag_m_V'"),
    ([(1.0, 1, -1)] * 3, "frequency_Hz,z_real_ohm,z_imag_mohm", r"unit 'mohm' is not accepted .* z_imag_ohm"),
    ([(1.0, 1, -1), (2.0, 1, -1)], None, r"2 data row\(s\) after the header; at least 3"),
])
def test_csv_errors_name_file_line_column(tmp_path, rows, header, expected):
    p = write(tmp_path, "z.csv", csv_text(rows, header or "frequency_Hz,z_real_ohm,z_imag_ohm"))
    with pytest.raises(MeasurementError, match=expected):
        read_impedance(p)


def test_record_in_memory_checks():
    with pytest.raises(MeasurementError, match="point 1: impedance .* is not finite"):
        ImpedanceRecord(F[:3], [1.0, np.nan, 2.0])
    with pytest.raises(MeasurementError, match="4 frequencies but 3 impedances"):
        ImpedanceRecord(F, Z[:3])


def test_is_impedance_file_tells_time_records_apart(tmp_path):
    t = write(tmp_path, "run.csv", "# drive_hold = zoh\ntime_s,voltage_V,current_A\n0,0,0\n")
    assert not is_impedance_file(t)
    assert is_impedance_file(tmp_path / "anything.DTA")          # by suffix (need not exist)
    assert not is_impedance_file(t, potentiostat="autolab")      # a time record stays one
    assert is_impedance_file(write(tmp_path, "eis.txt", "Freq/Hz,Z'/ohm\n"), potentiostat="chinstruments")
    assert not is_impedance_file(tmp_path / "missing.csv")
    assert is_impedance_file(write(tmp_path, "q.csv", '"frequency_Hz","z_real_ohm","z_imag_ohm"\n'))


# ----------------------------------------------------------------------------- potentiostat exports
def gamry(f, z):
    head = "EXPLAIN\nTAG\tEISPOT\nTITLE\tLABEL\tPotentiostatic EIS\nZCURVE\tTABLE\n"
    head += "\tPt\tTime\tFreq\tZreal\tZimag\tZsig\tZmod\tZphz\n\t#\ts\tHz\tohm\tohm\tV\tohm\t°\n"
    rows = "".join(f"\t{k}\t{k}\t{float(fk)!r}\t{float(zk.real)!r}\t{float(zk.imag)!r}\t1\t{float(abs(zk))!r}\t0\n"
                   for k, (fk, zk) in enumerate(zip(f, z)))
    return head + rows


def biologic(f, z):
    cols = ["freq/Hz", "Re(Z)/Ohm", "-Im(Z)/Ohm", "|Z|/Ohm", "cycle number"]
    head = "EC-Lab ASCII FILE\nNb header lines : 4\n\n" + "\t".join(cols) + "\n"
    return head + "".join(f"{float(fk)!r}\t{float(zk.real)!r}\t{-float(zk.imag)!r}\t{float(abs(zk))!r}\t1\n"
                          for fk, zk in zip(f, z))


def zplot(f, z):
    head = "ZPlot2 ASCII\nEnd Comments\n"
    return head + "".join(f"{float(fk)!r}\t0\t0\t0\t{float(zk.real)!r}\t{float(zk.imag)!r}\t0\n"
                          for fk, zk in zip(f, z))


def autolab(f, z):
    head = "Freq (Hz),Time (s),E (V),I (A),Z' (Ohm),Z'' (Ohm)\n"
    return head + "".join(f"{float(fk)!r},0,0,0,{float(zk.real)!r},{float(zk.imag)!r}\n" for fk, zk in zip(f, z))


@pytest.mark.parametrize("name, maker, potentiostat", [
    ("sweep.DTA", gamry, None), ("sweep.mpt", biologic, None), ("sweep.z", zplot, None),
    ("sweep.txt", autolab, "autolab"),
])
def test_potentiostat_exports_through_impedance_py(tmp_path, name, maker, potentiostat):
    pytest.importorskip("impedance.preprocessing")
    p = write(tmp_path, name, maker(F, Z))
    assert is_impedance_file(p, potentiostat)
    rec = read_impedance(p, potentiostat)
    np.testing.assert_allclose(rec.frequency_Hz, F, rtol=1e-15)
    np.testing.assert_allclose(rec.impedance_ohm, Z, rtol=1e-15)     # BioLogic's -Im(Z) sign handled
    assert rec.tip_per_volt_m_V is None and rec.reader == (potentiostat or rec.meta["potentiostat"])


def test_bad_export_and_unknown_potentiostat(tmp_path):
    pytest.importorskip("impedance.preprocessing")
    p = write(tmp_path, "broken.mpt", "EC-Lab ASCII FILE\nNb header lines : 3\nfreq/Hz\tfoo\n1\t2\n")
    with pytest.raises(MeasurementError, match=r"broken\.mpt: not a readable biologic impedance export .*"
                                               r"--potentiostat"):
        read_impedance(p)
    with pytest.raises(MeasurementError, match=r"potentiostat 'solartron' is not supported; allowed: csv, gamry"):
        read_impedance(p, "solartron")
    dup = write(tmp_path, "dup.DTA", gamry(np.array([10.0, 10.0, 1.0]), Z[:3]))
    with pytest.raises(MeasurementError, match=r"dup\.DTA, point 1: frequency_Hz = 10\.0 Hz appears twice"):
        read_impedance(dup)


def test_missing_impedance_py_is_a_clear_error(tmp_path, monkeypatch):
    p = write(tmp_path, "sweep.DTA", gamry(F, Z))
    monkeypatch.setitem(sys.modules, "impedance", None)          # import impedance -> ImportError
    with pytest.raises(MeasurementError, match=r"sweep\.DTA: .*optional dependency impedance\.py: "
                                               r"`pip install impedance`"):
        read_impedance(p)
