"""A long ``simulate`` killed with SIGTERM while it writes its CSV leaves the previous output
byte-identical and no temporary file (issue: safe writes)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time


def test_sigterm_during_the_csv_write_keeps_the_previous_output(tmp_path):
    out = tmp_path / "run.csv"
    out.write_text("# previous good output\ntime_s,voltage_V\n0,0\n")
    before = out.read_bytes()
    cmd = [sys.executable, "-m", "pyactuator", "simulate", "--preset", "paper-9375x2000x200", "--cells", "5",
           "--duration", "100", "--step", "1e-4", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp.csv") and p.stat().st_size > 0]:
            assert proc.poll() is None, "simulate finished before it started writing"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)                 # killed half-way through the CSV
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "terminated" in err and "Traceback" not in err
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.csv"]
