"""The SPICE library element (.subckt NAME clamp ret tip) against the native solver, and the
spice3 dialect of the generated decks (issue 13 items 5-6).

Achieved when written (ngspice 39, 10 cells, paper 9375 um sample, 1 V pulse through 20 ohm):
clamp current within 4e-10 of its peak, tip within 1.1e-5 of its peak with the default two
modes (1.1e-7 with all ten, 3e-5 undamped, 1.4e-6 with every linear effect).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import needs_ngspice

import pyactuator as pa
from pyactuator.cli import main
from pyactuator.model.actuator import ActuatorModel
from pyactuator.spice.library import ELEMENT_LETTERS, PulseSource, library_deck, library_text, modal_analogue
from pyactuator.spice.netlist import read_print_table, standalone_netlist

PRESET = "paper-9375x2000x200"
CELLS = 10
R_SERIES = 20.0
PULSE = PulseSource(0.0, 1.0, 1e-3, 1e-3, 1e-3, 20e-3)
DURATION, MAX_STEP = 0.06, 1e-5
LINEAR_EFFECTS = ("leakage", "surface_resistance", "ion_diffusion", "strain_lag", "timoshenko")


def _params(damping: bool = True):
    p = pa.preset(PRESET)
    return p if damping else p.replace(damping_N_s_m2=0.0)


def _ngspice(tmp_path, deck: str, name: str = "deck.cir") -> str:
    (tmp_path / name).write_text(deck)
    proc = subprocess.run(["ngspice", "-b", name], cwd=tmp_path, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0 and "error" not in proc.stdout.lower(), proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc.stdout


def run_library(tmp_path, disc, dialect="ngspice", modes=None, ret_offset_V=None):
    """(t [s], clamp current [A], tip [um]) of the library deck run by ``ngspice -b``."""
    lib = tmp_path / "act.lib"
    lib.write_text(library_text(disc, "IPA", modes=modes))
    deck = library_deck(str(lib), "IPA", PULSE, R_SERIES, DURATION, MAX_STEP, dialect=dialect, output_name="o.txt")
    if ret_offset_V is not None:   # the return electrode floats at a DC offset; the source rides on it
        deck = (deck.replace("Vin in 0 ", "Vin in ret ").replace("Xact clamp 0 tip", "Xact clamp ret tip")
                .replace("Rser in clamp", f"Vret ret 0 DC {ret_offset_V}\nRser in clamp"))
    out = _ngspice(tmp_path, deck)
    if dialect == "spice3":
        table = read_print_table(out)
        return table["time"], -table["vin#branch"], table["v(tip)"]
    d = np.loadtxt(tmp_path / "o.txt", skiprows=1)
    return d[:, 0], d[:, 1], d[:, 2]


def native(params, effects, t_s):
    """Clamp current [A] and tip [um] of the native solver, the series resistor as contact resistance."""
    model = ActuatorModel(params.with_effect_parameters("contact_resistance", contact_resistance_ohm=R_SERIES),
                          tuple(effects) + ("contact_resistance",))
    sol = pa.Simulation(model, CELLS, "native").solve(pa.PiecewiseLinear(*PULSE.corners()), t_s=t_s)
    return sol.current_A, sol.tip_displacement_m * 1e6


def peak_error(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


@needs_ngspice
@pytest.mark.parametrize("effects, damping, modes, tol_tip", [
    ((), True, None, 1e-4),        # default: modes below 10x the first (2 of 10), the rest static
    ((), True, 10, 3e-6),          # every mode
    ((), False, None, 3e-4),       # undamped beam (no modal resistor)
    (LINEAR_EFFECTS, True, None, 1.5e-5),
])
def test_library_deck_matches_native_solver(tmp_path, effects, damping, modes, tol_tip):
    params = _params(damping)
    disc = ActuatorModel(params, effects).discretise(CELLS)
    t, i_sp, tip_sp = run_library(tmp_path, disc, modes=modes)
    i_nat, tip_nat = native(params, effects, t)
    assert np.abs(tip_nat).max() > 0.1 and np.abs(i_nat).max() > 1e-3
    assert peak_error(i_sp, i_nat) < 5e-9          # the issue asks for 1e-3
    assert peak_error(tip_sp, tip_nat) < tol_tip


@needs_ngspice
def test_library_spice3_dialect_and_floating_return_match_ngspice_dialect(tmp_path):
    """The spice3 deck prints what the ngspice deck writes; ret at +5 V changes nothing."""
    disc = ActuatorModel(_params()).discretise(CELLS)
    t, i_ng, tip_ng = run_library(tmp_path, disc)
    t3, i_3, tip_3 = run_library(tmp_path, disc, dialect="spice3")
    assert t3.size == t.size and np.allclose(t3, t, rtol=1e-6, atol=0)   # the same time points, printed to 7 digits
    assert peak_error(i_3, i_ng) < 2e-5 and peak_error(tip_3, tip_ng) < 3e-6   # achieved 3.3e-6, 2.9e-7
    tf, i_f, tip_f = run_library(tmp_path, disc, ret_offset_V=5.0)
    i_nat, tip_nat = native(_params(), (), tf)
    assert peak_error(i_f, i_nat) < 5e-9 and peak_error(tip_f, tip_nat) < 1e-4


@needs_ngspice
@pytest.mark.parametrize("effects", [(), LINEAR_EFFECTS], ids=["plain", "linear-effects"])
def test_library_ac_analysis_matches_native_frequency_response(tmp_path, effects):
    """ngspice .ac of the element: Z and tip/V equal the native frequency response; all modes kept: exact
    (achieved 2e-13, 2e-14); default: truncation error 3.4e-5 of |tip/V| up to 100 Hz."""
    from pyactuator.solvers.frequency import frequency_response
    from pyactuator.spice import get_backend

    model = ActuatorModel(_params(), effects)
    disc = model.discretise(CELLS)
    for modes, tol in ((disc.beam.modes[0].size, 1e-12), (None, 3e-4)):
        (tmp_path / "act.lib").write_text(library_text(disc, "IPA", modes=modes))
        deck = (f"ac\n.include {tmp_path / 'act.lib'}\nVin clamp 0 DC 0 AC 1\nXact clamp 0 tip IPA\n"
                ".ac dec 10 0.1 1e4\n.end\n")
        res = get_backend("subprocess").run(deck, ["v(tip)", "i(vin)"])
        nat = frequency_response(model, res.scale, cells=CELLS)
        assert np.abs(1 / (-res["i(vin)"]) / nat.impedance_ohm - 1).max() < 2e-12
        err = np.abs(res["v(tip)"] / (1e6 * nat.tip_per_volt_m_V) - 1)
        assert err[res.scale <= (1e4 if modes else 100.0)].max() < tol, (modes, err.max())


@needs_ngspice
def test_library_static_tip_is_the_closed_form(tmp_path):
    """Equal charge in every cell: tip = kappa L^2 / 2 with kappa = 2 alpha rho / h (DC operating point)."""
    params = _params()
    disc = ActuatorModel(params).discretise(CELLS)
    g = params.geometry
    rho = params.electrochemical.capacitance_F / (g.width_m * g.thickness_m * g.length_m)   # per volt
    tip_um = 1e6 * 2 * params.coupling.strain_to_charge_m3_C * rho / g.thickness_m * g.length_m**2 / 2
    for modes in (0, 1, None, 10):
        assert modal_analogue(disc, modes).static_weights_um_V.sum() == pytest.approx(tip_um, rel=1e-12)
    (tmp_path / "act.lib").write_text(library_text(disc, "IPA"))
    out = _ngspice(tmp_path, "op\n.include act.lib\nV1 clamp 0 DC 1\nX1 clamp 0 tip IPA\n.op\n.end\n")
    m = re.search(r"^\s*tip\s+(\S+)", out, re.MULTILINE)
    assert m and float(m.group(1)) == pytest.approx(tip_um, rel=1e-6)


def test_library_holds_standard_elements_only():
    disc = ActuatorModel(_params(), LINEAR_EFFECTS).discretise(CELLS)
    text = library_text(disc, "IPA")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("*")]
    assert lines[0] == ".subckt IPA clamp ret tip" and lines[-1] == ".ends IPA"
    body = lines[1:-1]
    assert body and {ln[0].upper() for ln in body} <= set(ELEMENT_LETTERS)
    assert not any(ln.lstrip().startswith(".") for ln in body)
    assert not any(".control" in ln.lower() or "{" in ln or "'" in ln for ln in lines)   # no control, no expression
    names = [ln.split()[0].lower() for ln in body]
    assert len(set(names)) == len(names)


def test_library_refuses_non_linear_effects_and_bad_names():
    disc = ActuatorModel(_params(), ("nonlinear_capacitance",)).discretise(CELLS)
    with pytest.raises(pa.ParameterError, match="non-linear"):
        library_text(disc, "IPA")
    lin = ActuatorModel(_params()).discretise(CELLS)
    for bad in ("9x", "a b", ""):
        with pytest.raises(pa.ParameterError, match="SPICE identifier"):
            library_text(lin, bad)
    with pytest.raises(pa.ParameterError, match="modes"):
        library_text(lin, "IPA", modes=11)


@needs_ngspice
def test_standalone_deck_spice3_dialect_matches_ngspice_dialect(tmp_path):
    ckt = ActuatorModel(_params().replace(sheet_resistance_ohm_sq=20.0)).discretise(6).circuit
    wave = pa.SquareWave(1.0, 2.0)
    ng = standalone_netlist(ckt, wave, 0.5, 1e-3, "ng.out.txt")
    s3 = standalone_netlist(ckt, wave, 0.5, 1e-3, dialect="spice3")
    assert ".control" not in s3 and ".print tran i(vdrive) v(c0)" in s3
    _ngspice(tmp_path, ng, "ng.cir")
    table = read_print_table(_ngspice(tmp_path, s3, "s3.cir"))
    d = np.loadtxt(tmp_path / "ng.out.txt", skiprows=1)
    assert np.allclose(table["time"], d[:, 0], rtol=1e-6, atol=0)
    assert peak_error(-table["vdrive#branch"], d[:, 1]) < 2e-5
    q = np.array([c.C_F * table[f"v({c.node})"] for c in ckt.capacitors])
    assert peak_error(q, d[:, 2:].T) < 2e-5


def test_netlist_command_writes_library_and_refuses_bad_options(tmp_path, capsys):
    lib = tmp_path / "a.lib"
    assert main(["netlist", "--preset", PRESET, "--cells", "4", "--subckt", "IPA", "--modes", "1", "-o", str(lib)]) == 0
    assert lib.read_text() == library_text(ActuatorModel(_params()).discretise(4), "IPA", modes=1)
    cir = tmp_path / "a.cir"
    assert main(["netlist", "--preset", PRESET, "--cells", "4", "--dialect", "spice3", "-o", str(cir)]) == 0
    assert ".print tran" in cir.read_text() and ".control" not in cir.read_text()
    capsys.readouterr()
    for bad in (["--subckt", "1x"], ["--modes", "2"], ["--subckt", "A", "--mode-cutoff", "-5"],
                ["--subckt", "A", "--add", "nonlinear_capacitance"], ["--dialect", "spice3", "--add",
                                                                       "nonlinear_capacitance"]):
        assert main(["netlist", "--preset", PRESET, "--cells", "4", *bad, "-o", str(tmp_path / "b.lib")]) == 2
        assert "error" in capsys.readouterr().err
    assert not (tmp_path / "b.lib").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []   # no temporary file left


def test_docs_show_the_library_deck_as_generated():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "netlist.md").read_text()
    shown = re.search(r"<!-- library deck -->\n```\n(.*?)```", doc, re.S).group(1)
    assert shown == library_deck("actuator.lib", "IPA", PULSE, R_SERIES, DURATION, MAX_STEP,
                                 output_name="library_deck.out.txt")
