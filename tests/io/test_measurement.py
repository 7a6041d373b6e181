"""Measurement CSV I/O: exact round trips, bench unit variants, missing samples, clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyactuator import PiecewiseLinear, Simulation, SquareWave
from pyactuator.errors import MeasurementError
from pyactuator.io.measurement import (
    Measurement,
    read_force_displacement,
    read_measurement,
    with_noise,
)


@pytest.fixture(scope="module")
def solution():
    from pyactuator.model.parameters import preset

    t = np.arange(0, 4.0001, 0.01)
    return Simulation(preset("paper-9375x2000x200")).solve(SquareWave(1.5, 0.5), t_s=t, fields=True)


def write(tmp_path, text, name="m.csv"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# ----------------------------------------------------------------------------- round trips
def test_solution_csv_round_trip_is_exact(solution, tmp_path):
    path = tmp_path / "sim.csv"
    solution.to_csv(path, displacement_at_m=[0.005, 0.0025])
    m = read_measurement(path)
    assert np.array_equal(m.t_s, solution.t_s)
    assert np.array_equal(m.voltage_V, solution.voltage_V)
    assert np.array_equal(m.current_A, solution.current_A)
    assert np.array_equal(m.tip_displacement_m, solution.tip_displacement_m)
    assert m.positions_m == [0.0025, 0.005]
    assert np.array_equal(m.displacement_at(0.005), solution.displacement_at(0.005))
    assert m.meta["parameters"] == "paper-9375x2000x200"
    assert m.conversions == []
    assert m.source == str(path)


def test_measurement_csv_round_trip_keeps_nan(solution, tmp_path):
    m = Measurement.from_solution(solution, [0.005])
    m.current_A[[3, 10, 11]] = np.nan
    m.displacements_m[0.005][5] = np.nan
    m.to_csv(tmp_path / "a.csv")
    back = read_measurement(tmp_path / "a.csv")
    assert np.array_equal(back.current_A, m.current_A, equal_nan=True)
    assert np.isnan(back.current_A[[3, 10, 11]]).all()
    assert np.array_equal(back.displacement_at(0.005), m.displacement_at(0.005), equal_nan=True)
    assert np.array_equal(back.tip_displacement_m, m.tip_displacement_m)


def test_channels_and_signal_interface(solution):
    m = Measurement.from_solution(solution, [0.005])
    assert list(m.channels()) == ["current_A", "tip_displacement_m", "displacement_m@0.005"]
    assert m.solver == "measurement"
    assert m.duration_s == pytest.approx(4.0)
    assert m.sample_step_s == pytest.approx(0.01)


# ----------------------------------------------------------------------------- bench variants
def test_unit_variants_are_converted_and_recorded(tmp_path, capsys):
    text = ("# bench = rig 2\n"
            "time_ms,voltage_mV,current_uA,tip_displacement_um,displacement_mm@0.005,displacement_um@2.5mm\n"
            "0,0,0,0,0,0\n"
            "10,1500,2300,1.5,0.0004,0.1\n"
            "20,1500,2200,,0.0005,\n")
    m = read_measurement(write(tmp_path, text))
    assert np.allclose(m.t_s, [0.0, 0.01, 0.02], rtol=1e-15)
    assert np.allclose(m.voltage_V, [0.0, 1.5, 1.5])
    assert np.allclose(m.current_A, [0.0, 2.3e-3, 2.2e-3])
    assert m.tip_displacement_m[1] == pytest.approx(1.5e-6)
    assert np.isnan(m.tip_displacement_m[2])
    assert m.positions_m == [0.0025, 0.005]
    assert m.displacement_at(0.005)[2] == pytest.approx(5e-7)
    assert m.displacement_at(0.0025)[1] == pytest.approx(1e-7)
    assert np.isnan(m.displacement_at(0.0025)[2])
    conv = "\n".join(m.conversions)
    for fragment in ["time_ms -> time_s", "voltage_mV -> voltage_V", "current_uA -> current_A (x 1e-06)",
                     "tip_displacement_um -> tip_displacement_m", "displacement_mm@0.005 -> displacement_m@0.005",
                     "displacement_um@2.5mm -> displacement_m@0.0025"]:
        assert fragment in conv
    assert m.meta == {"bench": "rig 2"}
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


@pytest.mark.parametrize("header,factor", [("current_mA", 1e-3), ("current_\u00b5A", 1e-6), ("current_\u03bcA", 1e-6),
                                           ("tip_displacement_mm", 1e-3)])
def test_more_unit_variants(tmp_path, header, factor):
    m = read_measurement(write(tmp_path, f"time_s,voltage_V,{header}\n0,0,1\n1,1,2\n2,1,3\n"))
    arr = m.current_A if header.startswith("current") else m.tip_displacement_m
    assert np.allclose(arr, np.array([1, 2, 3]) * factor)
    assert len(m.conversions) == 1


def test_missing_samples_are_nan_not_zero(tmp_path):
    m = read_measurement(write(tmp_path, "time_s,voltage_V,current_A,tip_displacement_m\n"
                                         "0,0,,1e-6\n0.1,1,nan,\n0.2,1,3e-3,2e-6\n"))
    assert np.isnan(m.current_A[:2]).all() and m.current_A[2] == 3e-3
    assert np.isnan(m.tip_displacement_m[1])
    assert m.tip_displacement_m[0] == 1e-6


def test_absent_columns_are_none(tmp_path):
    m = read_measurement(write(tmp_path, "time_s,voltage_V\n0,0\n1,1\n2,1\n"))
    assert m.current_A is None and m.tip_displacement_m is None and m.displacements_m == {}
    assert m.channels() == {}


def test_tab_delimited_file(tmp_path):
    m = read_measurement(write(tmp_path, "time_s\tvoltage_V\tcurrent_A\n0\t0\t0\n1\t1\t1e-3\n2\t1\t5e-4\n"))
    assert np.allclose(m.current_A, [0, 1e-3, 5e-4])


def test_mechanical_record_without_voltage(tmp_path):
    path = write(tmp_path, "time_s,tip_displacement_um\n0,10\n1e-4,9\n2e-4,8\n")
    with pytest.raises(MeasurementError, match="missing column voltage_V"):
        read_measurement(path)
    m = read_measurement(path, require_voltage=False)
    assert m.voltage_V is None and np.allclose(m.tip_displacement_m, [1e-5, 9e-6, 8e-6])
    with pytest.raises(MeasurementError, match="no voltage_V column"):
        m.drive()


# ----------------------------------------------------------------------------- errors
HEADER = "time_s,voltage_V,current_A\n"
ERROR_CASES = [
    # (body after the metadata, expected line, column named, message fragment)
    (HEADER + "0,0,0\n1,1,1\n0.5,1,1\n", 5, "time_s", "time goes backwards"),
    (HEADER + "0,0,0\n1,1,1\n1,1,1\n", 5, "time_s", "duplicated time"),
    (HEADER + "0,0,0\n1,,1\n2,1,1\n", 4, "voltage_V", "missing value"),
    (HEADER + "0,0,0\n1,nan,1\n2,1,1\n", 4, "voltage_V", "missing value"),
    (HEADER + "0,0,0\n1,1,abc\n2,1,1\n", 4, "current_A", "'abc' is not a number"),
    (HEADER + "0,0,0\n1,1,inf\n2,1,1\n", 4, "current_A", "not a finite number"),
    ("time_s,voltage_V,curent_A\n0,0,0\n1,1,1\n2,1,1\n", 2, "curent_A", "unknown column (did you mean current_A?)"),
    ("time_s,voltage_V,current_nA\n0,0,0\n1,1,1\n2,1,1\n", 2, "current_nA",
     "accepted: current_A, current_mA, current_uA"),
    ("time_s,voltage_V,current\n0,0,0\n1,1,1\n2,1,1\n", 2, "current", "gives no unit"),
    ("time_s,voltage_V,tip_displacement_nm\n0,0,0\n1,1,1\n2,1,1\n", 2, "tip_displacement_nm",
     "accepted: tip_displacement_m, tip_displacement_mm, tip_displacement_um"),
    ("time_s,voltage_V,displacement_m@far\n0,0,0\n1,1,1\n2,1,1\n", 2, "displacement_m@far", "position"),
    ("time_s,voltage_V,current_A,current_mA\n0,0,0,0\n1,1,1,1\n2,1,1,1\n", 2, "current_mA", "already given"),
    (HEADER + "0,0,0\n1,1\n2,1,1\n", 4, "3 columns", "2 cells"),
    (HEADER + "0,0,0\n1,1,1\n", 2, "", "at least 3 samples"),
    ("voltage_V,current_A\n0,0\n1,1\n2,1\n", 2, "time_s", "missing column"),
]


@pytest.mark.parametrize("body,line,column,fragment", ERROR_CASES)
def test_bad_files_name_file_line_and_column(tmp_path, body, line, column, fragment):
    path = write(tmp_path, "# sample = x\n" + body)
    with pytest.raises(MeasurementError) as exc:
        read_measurement(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}:{line}:"), msg
    assert column in msg and fragment in msg, msg


def test_unknown_column_suggests_and_lists_allowed(tmp_path):
    path = write(tmp_path, "time_s,voltage_V,curent_A\n0,0,0\n1,1,1\n2,1,1\n")
    with pytest.raises(MeasurementError) as exc:
        read_measurement(path)
    assert "did you mean current_A?" in str(exc.value) and "tip_displacement_um" in str(exc.value)


def test_unreadable_and_empty_files(tmp_path):
    with pytest.raises(MeasurementError, match="cannot read"):
        read_measurement(tmp_path / "nope.csv")
    with pytest.raises(MeasurementError, match="no header row"):
        read_measurement(write(tmp_path, "# only = metadata\n\n"))


def test_displacement_at_unknown_position_lists_positions(solution):
    m = Measurement.from_solution(solution, [0.005])
    with pytest.raises(MeasurementError, match="at: 0.005"):
        m.displacement_at(0.001)


# ----------------------------------------------------------------------------- drive, charge, noise
def test_drive_is_the_measured_voltage(solution):
    m = Measurement.from_solution(solution)
    d = m.drive()
    assert isinstance(d, PiecewiseLinear)
    assert np.array_equal(d(m.t_s), m.voltage_V)
    m.t_s = m.t_s - 1.0
    with pytest.raises(MeasurementError, match="rest state is at t = 0"):
        m.drive()


def test_charge_bridges_missing_samples_and_subtracts_leakage(solution):
    from scipy.integrate import cumulative_trapezoid

    m = Measurement.from_solution(solution)
    full = m.charge_C()
    assert np.allclose(full, cumulative_trapezoid(solution.current_A, solution.t_s, initial=0.0), rtol=0, atol=1e-15)
    gap = Measurement.from_solution(solution)
    gap.current_A[150] = np.nan          # t = 1.5 s, in the middle of a smooth decay
    assert abs(gap.charge_C()[-1] - full[-1]) < 1e-3 * abs(full).max()
    leak = m.charge_C(leakage_resistance_ohm=1e4)
    expected = full - cumulative_trapezoid(m.voltage_V / 1e4, m.t_s, initial=0.0)
    assert np.allclose(leak, expected, rtol=0, atol=1e-15)


def test_with_noise_is_reproducible(solution):
    m = Measurement.from_solution(solution, [0.005])
    a = with_noise(m, current_A=1e-5, displacement_m=1e-6, seed=3)
    b = with_noise(m, current_A=1e-5, displacement_m=1e-6, seed=3)
    assert np.array_equal(a.current_A, b.current_A)
    assert np.std(a.current_A - m.current_A) == pytest.approx(1e-5, rel=0.15)
    assert np.std(a.tip_displacement_m - m.tip_displacement_m) == pytest.approx(1e-6, rel=0.15)
    assert not np.array_equal(a.displacement_at(0.005), m.displacement_at(0.005))
    assert np.array_equal(a.voltage_V, m.voltage_V)


def test_in_memory_validation():
    with pytest.raises(MeasurementError, match="strictly increasing"):
        Measurement(np.array([0.0, 1.0, 1.0]), np.zeros(3))
    with pytest.raises(MeasurementError, match="2 samples but time_s has 3"):
        Measurement(np.arange(3.0), np.zeros(3), current_A=np.zeros(2))
    with pytest.raises(MeasurementError, match="voltage_V sample 1"):
        Measurement(np.arange(3.0), np.array([0.0, math.nan, 1.0]))


def test_plot_draws_the_channels(solution):
    from pyactuator.plotting import pyplot
    from pyactuator.plotting.signals import plot_measurement

    m = Measurement.from_solution(solution)
    axes = plot_measurement(m)
    assert [a.get_ylabel() for a in axes] == ["voltage [V]", "clamp current [mA]", "tip displacement [µm]"]
    assert [len(a.get_lines()) for a in axes] == [1, 1, 1]
    assert np.array_equal(axes[0].get_lines()[0].get_ydata(), m.voltage_V)
    assert np.array_equal(axes[1].get_lines()[0].get_ydata(), m.current_A * 1e3)
    assert np.array_equal(axes[2].get_lines()[0].get_ydata(), m.tip_displacement_m * 1e6)
    assert axes[1].get_lines()[0].get_label() == "measurement"
    mech = Measurement(m.t_s, None, None, m.tip_displacement_m)
    (ax,) = plot_measurement(mech, label="laser")
    assert ax.get_ylabel() == "displacement [µm]" and len(ax.figure.axes) == 1
    (line,) = ax.get_lines()
    assert line.get_label() == "laser"
    assert np.max(line.get_ydata()) == pytest.approx(np.max(m.tip_displacement_m) * 1e6, rel=1e-12)
    pyplot().close("all")


# ----------------------------------------------------------------------------- force-displacement
def test_force_displacement_reader(tmp_path):
    text = "# probe = FT-S\ndisplacement_um,force_mN\n10,0.01\n20,0.02\n30,0.03\n"
    fd = read_force_displacement(write(tmp_path, text))
    assert np.allclose(fd.displacement_m, [1e-5, 2e-5, 3e-5]) and np.allclose(fd.force_N, [1e-5, 2e-5, 3e-5])
    assert len(fd.conversions) == 2 and fd.meta == {"probe": "FT-S"}
    with pytest.raises(MeasurementError) as exc:
        read_force_displacement(write(tmp_path, "displacement_m,force_kN\n1,1\n2,2\n3,3\n", "b.csv"))
    assert ":1:" in str(exc.value) and "force_N, force_mN, force_uN" in str(exc.value)
    with pytest.raises(MeasurementError, match=r":3: column 'force_N': missing value"):
        read_force_displacement(write(tmp_path, "displacement_m,force_N\n1,1\n2,\n3,3\n", "c.csv"))


def test_quoted_headers_and_cells_are_read_and_foreign_columns_ignored_with_a_note(tmp_path):
    p = tmp_path / "q.csv"
    p.write_text('"time_ms","voltage_V","temperature_C","tip_displacement_um"\n'
                 '0,"0",25,0\n10,1.5,25,"1.0"\n20,1.5,25.1,2.0\n')
    m = read_measurement(p)
    assert np.array_equal(m.t_s, [0, 0.01, 0.02]) and np.allclose(m.tip_displacement_m, [0, 1e-6, 2e-6])
    assert m.ignored == ["temperature_C"] and m.current_A is None
    text = m.describe()
    assert "channels used: voltage_V, tip_displacement_m" in text
    assert "converted time_ms -> time_s (x 0.001)" in text and "ignored column(s) temperature_C" in text
    assert "no current_A column" in text


@pytest.mark.parametrize("body, line, message", [
    ("".join(f"{k * 10},1,0\n" for k in range(5)), 1, "median time step 10 s"),         # ms under time_s
    ("0,1,0\n0.01,1,0\n0.02,1,0\n5.02,1,0\n5.03,1,0\n", 5, "a gap of 5 s between t = 0.02 s (line 4)"),
    ("0,1,0\n0.01,2e300,0\n0.02,1,0\n", 3, "2e+300 V is beyond the plausible range +/-1000 V"),
    ("0,1,0\n0.01,1,3\n0.02,1,0\n", 3, "3 m is beyond the plausible range +/-1 m"),
])
def test_implausible_sampling_and_magnitudes_are_refused_with_file_and_line(tmp_path, body, line, message):
    p = tmp_path / "bad.csv"
    p.write_text("time_s,voltage_V,tip_displacement_m\n" + body)
    with pytest.raises(MeasurementError) as exc:
        read_measurement(p)
    assert str(exc.value).startswith(f"{p}:{line}: ") and message in str(exc.value)
