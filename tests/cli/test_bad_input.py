"""Bad input never ends in a traceback or a silently wrong result (issue 11 item 5).

Each case runs the command in-process (an uncaught exception or a warning — pytest turns
warnings into errors — fails the test), expects exit 2 and one message that names the file /
option / value and what is allowed, and checks that an existing output file is byte-identical
afterwards.  The inputs are variants of one record written by ``simulate``.
"""

from __future__ import annotations

import pytest

from pyactuator.cli import main

PRESET = ["--preset", "paper-9375x2000x200"]


def _rows(path):
    lines = path.read_text().splitlines()
    meta = [ln for ln in lines if ln.startswith("#")]
    body = [ln for ln in lines if not ln.startswith("#")]
    return meta, body[0].split(","), [r.split(",") for r in body[1:]]


def _write(path, meta, header, rows):
    path.write_text("\n".join(meta + [",".join(header)] + [",".join(r) for r in rows]) + "\n")
    return path


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    good = d / "good.csv"
    assert main(["simulate", *PRESET, "--duration", "20", "--step", "0.01", "--out", str(good)]) == 0
    meta, hdr, rows = _rows(good)
    t = [float(r[0]) for r in rows]
    files = {"good": good}
    files["ms"] = _write(d / "ms.csv", meta, hdr, [[repr(x * 1000)] + r[1:] for x, r in zip(t, rows)])
    files["tms"] = _write(d / "tms.csv", meta, ["time_ms"] + hdr[1:],
                          [[repr(x * 1000)] + r[1:] for x, r in zip(t, rows)])
    files["neg"] = _write(d / "neg.csv", meta, hdr, [[repr(x - 1)] + r[1:] for x, r in zip(t, rows)])
    files["gap"] = _write(d / "gap.csv", meta, hdr, [r for x, r in zip(t, rows) if not 5 <= x < 10])
    files["short"] = _write(d / "short.csv", meta, hdr, [r for x, r in zip(t, rows) if x <= 5])
    files["quoted"] = _write(d / "quoted.csv", meta, [f'"{h}"' for h in hdr], rows)
    files["extra"] = _write(d / "extra.csv", meta, hdr + ["temperature_C"], [r + ["25"] for r in rows])
    i = hdr.index("current_A")
    files["nocur"] = _write(d / "nocur.csv", meta, hdr[:i] + hdr[i + 1:], [r[:i] + r[i + 1:] for r in rows])
    files["absurd"] = _write(d / "absurd.csv", meta, hdr, [[r[0], repr(float(r[1]) * 1e300)] + r[2:] for r in rows])
    return files


def _refused(capsys, argv, *fragments, out=None):
    """Exit 2, one message with every fragment, no traceback; ``out`` (an existing file) unchanged."""
    before = out.read_bytes() if out is not None else None
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("error:") == 1, err
    for f in fragments:
        assert f in err, (f, err)
    if out is not None:
        assert out.read_bytes() == before
    return err


@pytest.fixture
def old_out(tmp_path):
    p = tmp_path / "out.csv"
    p.write_text("# an earlier good result\ntime_s,voltage_V\n0,0\n")
    return p


def test_too_many_cells_is_refused_with_the_memory_estimate(capsys, old_out):
    _refused(capsys, ["simulate", *PRESET, "--cells", "100000", "--out", str(old_out)],
             "--cells 100000", "GiB", "or fewer", out=old_out)


def test_milliseconds_under_a_time_s_header(capsys, records, tmp_path):
    js = tmp_path / "c.json"
    js.write_text("{}\n")
    _refused(capsys, ["compare", str(records["ms"]), *PRESET, "--json", str(js)],
             f"{records['ms']}:", "median time step 10 s", "time_ms", out=js)


def test_drive_with_a_gap_and_drive_shorter_than_the_duration(capsys, records, old_out):
    _refused(capsys, ["simulate", *PRESET, "--drive", str(records["gap"]), "--out", str(old_out)],
             f"{records['gap']}:", "a gap of 5.01 s between t = 4.99 s", "split the record", out=old_out)
    _refused(capsys, ["simulate", *PRESET, "--drive", str(records["short"]), "--duration", "20",
                      "--out", str(old_out)], "ends at t = 5 s", "held for 15 s", "--duration <= 5", out=old_out)


def test_identify_damping_refuses_a_driven_record(capsys, records, tmp_path):
    js = tmp_path / "d.json"
    js.write_text("{}\n")
    _refused(capsys, ["identify", "damping", str(records["good"]), *PRESET, "--json", str(js)],
             "drive still changes after the release", "free decay", out=js)


def test_negative_start_time_and_positions_outside_the_beam(capsys, records, old_out):
    err = _refused(capsys, ["compare", str(records["neg"]), *PRESET], f"{records['neg']}:", "time starts at -1 s")
    assert "np.float64" not in err
    err = _refused(capsys, ["simulate", *PRESET, "--at", "0.5", "--out", str(old_out)],
                   "--at 0.5", "0 <= X_M <= 0.009375 m", out=old_out)
    assert "np.float64" not in err


def test_absurd_values_in_data_and_parameters(capsys, records, old_out):
    line = next(k for k, ln in enumerate(records["absurd"].read_text().splitlines(), 1) if "e+300" in ln)
    _refused(capsys, ["compare", str(records["absurd"]), *PRESET], f"{records['absurd']}:{line}: column 'voltage_V'",
             "beyond the plausible range +/-1000 V")
    _refused(capsys, ["simulate", *PRESET, "--set", "young_modulus_Pa=1e300", "--out", str(old_out)],
             "young_modulus_Pa = 1e+300", "plausible range", out=old_out)
    _refused(capsys, ["simulate", *PRESET, "--amplitude", "1e300", "--out", str(old_out)],
             "--amplitude 1e+300", out=old_out)
    _refused(capsys, ["simulate", *PRESET, "--duration", "1e300", "--out", str(old_out)],
             "output samples", out=old_out)


def test_quoted_headers_extra_columns_units_and_absent_channels_are_reported(capsys, records):
    assert main(["compare", str(records["quoted"]), str(records["extra"]), str(records["tms"]),
                 str(records["nocur"]), *PRESET]) == 0
    out = capsys.readouterr().out
    assert f"{records['quoted']}: 2005 samples" in out
    assert "ignored column(s) temperature_C" in out
    assert "converted time_ms -> time_s (x 0.001)" in out
    assert "channels used: voltage_V, tip_displacement_m" in out and "no current_A column" in out


def test_progress_is_silent_for_short_steps_and_reports_long_ones():
    import io
    import time

    from pyactuator.cli.common import Progress

    quick, slow = io.StringIO(), io.StringIO()
    with Progress("quick", after_s=0.5, stream=quick):
        pass
    with Progress("simulating", after_s=0.05, every_s=0.05, stream=slow):
        time.sleep(0.3)
    lines = slow.getvalue().splitlines()
    assert quick.getvalue() == "" and len(lines) >= 3
    assert lines[0].startswith("simulating: ") and lines[-1].startswith("simulating: done in 0.")
