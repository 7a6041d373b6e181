"""The bond graph is a true description of what is simulated (pyactuator.analysis.bondgraph).

State equations are derived from the assembled graph alone (junction structure + constitutive
laws, energy variables of the C and I elements as states) and compared with
``Discretisation.state_space()``.  The bond graph's states are energy variables, the model's
are physical: ``z = T x`` with T from ``energy_coordinates`` (capacitor charge q = C w, beam
relative rotation psi_j = dx w_j (D v)_j [minus the active part for the TF port], momentum
p = m vdot), so the test checks ``A_bg T = T A`` and ``B_bg = T B``.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.analysis.bondgraph import (
    BondGraph,
    build_bond_graph,
    cell_bond_graph,
    energy_coordinates,
    word_bond_graph,
)
from pyactuator.cli import main
from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.effects import Effect
from pyactuator.solvers.transformer import tf_state_space


def _compare(bg, A, B, T):
    """Max row-relative differences of (A, B) transformed to energy coordinates."""
    eq = bg.equations()
    At = T @ A @ np.linalg.inv(T)
    Bt = T @ B
    rowscale = np.max(np.abs(At), axis=1)
    assert np.all(rowscale > 0)
    errA = np.max(np.abs(eq.A - At) / rowscale[:, None])
    errB = np.max(np.abs(eq.B[:, 0] - Bt)) / np.max(np.abs(Bt))
    return eq, errA, errB


@pytest.mark.parametrize("cells", [1, 3, 10])
def test_state_equations_equal_the_simulated_ones(paper_sheet, cells):
    disc = pa.ActuatorModel(paper_sheet).discretise(cells)
    bg = build_bond_graph(disc, "mse")
    A, B, names = disc.state_space()
    eq, errA, errB = _compare(bg, A, B, energy_coordinates(disc, "mse"))
    assert len(eq.states) == len(names)
    assert errA < 1e-10 and errB < 1e-10
    # the clamp's flow source only enters through v0dot, which is zero
    assert eq.inputs == ["Se:V", "Sf:clamp"]


@pytest.mark.parametrize("cells", [1, 3, 10])
def test_tf_port_state_equations_equal_the_tf_model(paper_sheet, cells):
    disc = pa.ActuatorModel(paper_sheet).discretise(cells)
    bg = build_bond_graph(disc, "tf")
    A, B, _ = tf_state_space(disc)
    _, errA, errB = _compare(bg, A, B, energy_coordinates(disc, "tf"))
    assert errA < 1e-10 and errB < 1e-10


class _Lag(Effect):
    """A test-local strain lag (not registered)."""

    name = "test_lag"

    def strain_lag_time_s(self, params):
        return 0.05


@pytest.mark.parametrize("variant", ["leaky_contact", "no_sheet", "forward_literal", "ion_diffusion", "lag"])
def test_state_equations_for_other_circuits_and_couplings(paper, variant):
    params = paper.replace(sheet_resistance_ohm_sq=20.0)
    effects, coupling, layout = (), "curvature", "centred"
    if variant == "leaky_contact":
        params = params.replace(leakage_resistance_ohm=5e3, electrode_through_resistance_ohm=100.0,
                                contact_resistance_ohm=7.0)
    elif variant == "no_sheet":
        params = paper.replace(contact_resistance_ohm=3.0)           # all cells on one rail node
    elif variant == "forward_literal":
        coupling, layout = "paper", "forward"
    elif variant == "ion_diffusion":
        effects = ("ion_diffusion",)
    else:
        effects = (_Lag(),)
    disc = pa.ActuatorModel(params, effects, coupling).discretise(4, layout)
    A, B, _ = disc.state_space()
    eq, errA, errB = _compare(build_bond_graph(disc), A, B, energy_coordinates(disc))
    assert errA < 1e-10 and errB < 1e-10
    if variant == "lag":
        assert any(s.startswith("lag:") for s in eq.states)


def test_element_inventory(paper_sheet):
    disc = pa.ActuatorModel(paper_sheet).discretise(6)
    bg = build_bond_graph(disc)
    kinds = {}
    for e in bg.elements.values():
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    nb = disc.beam.cells
    assert kinds["C"] == len(disc.mna.state_nodes) + nb          # capacitor nodes + beam springs
    assert kinds["I"] == nb                                       # lumped masses
    assert kinds["R"] == len(disc.circuit.resistors) + nb         # circuit resistors + dampers
    assert kinds["MSe"] == nb and kinds["Se"] == 1 and kinds["Sf"] == 1
    masses = sorted(e.value for e in bg.of_kind("I"))
    assert np.isclose(sum(masses), disc.beam.mass_per_length_kg_m * disc.beam.dx_m * (nb - 0.5))
    np.testing.assert_allclose(sorted(masses), sorted(disc.beam.mass_diagonal), rtol=1e-14)


def test_causality_is_integral_and_consistent(paper_sheet):
    for port in ("mse", "tf"):
        disc = pa.ActuatorModel(paper_sheet).discretise(5)
        bg = build_bond_graph(disc, port)
        rep = bg.assign_causality()
        assert rep == {"derivative": [], "conflicts": []}
        for el in bg.elements.values():
            bs = bg.bonds_at(el.name)
            into = [(b.causality == "head") == (b.head == el.name) for b, _ in bs]
            if el.kind == "0":
                assert sum(into) == 1, el.name          # one bond sets the common effort
            elif el.kind == "1":
                assert sum(not v for v in into) == 1, el.name   # one bond sets the common flow
            elif el.kind == "C":
                assert into == [False]                  # integral: C gives the effort
            elif el.kind == "I":
                assert into == [True]                   # integral: I receives the effort
            elif el.kind == "Se":
                assert into == [False]
            elif el.kind == "TF":
                assert sorted(into) == [False, True]


def test_parallel_capacitors_are_a_derivative_causality_and_singular():
    bg = BondGraph("two C on one junction")
    bg.add("Se", "Se")
    bg.add("J", "0")
    bg.add("R", "R", value=1.0)
    bg.add("C1", "C", value=1.0)
    bg.add("C2", "C", value=2.0)
    bg.add("K", "1")
    bg.bond("Se", "K")
    bg.bond("K", "R")
    bg.bond("K", "J")
    bg.bond("J", "C1")
    bg.bond("J", "C2")
    rep = bg.assign_causality()
    assert rep["derivative"] == ["C2"]
    with pytest.raises(SimulationError, match="singular"):
        bg.equations()


def test_check_refuses_wrong_ports():
    bg = BondGraph("bad")
    bg.add("R", "R", value=1.0)
    bg.add("J", "0")
    bg.add("T", "TF", value=2.0)
    bg.bond("J", "R")
    bg.bond("J", "R")
    with pytest.raises(ParameterError, match="R: a R element needs 1 bond"):
        bg.check()
    with pytest.raises(ParameterError, match="kind"):
        bg.add("X", "Q")
    with pytest.raises(ParameterError, match="exists"):
        bg.add("R", "R")


def test_bond_powers_along_a_simulation(paper_sheet):
    """Every junction's power sum vanishes; R bonds carry R i^2, the source V i_clamp."""
    from pyactuator.analysis.power_model import PowerModel
    from pyactuator.solvers.native import NativeSolver

    disc = pa.ActuatorModel(paper_sheet).discretise(4)
    wave = pa.SquareWave(1.5, 0.5)
    sol = NativeSolver(disc).solve(wave, np.linspace(0, 2.0, 2001), fields=True)
    bg = build_bond_graph(disc)
    pm = PowerModel(disc)
    X = pm.states(sol)
    z = energy_coordinates(disc) @ X
    u = np.vstack([sol.voltage_V, np.zeros_like(sol.voltage_V)])
    e, f = bg.bond_variables(z, u)
    res = bg.junction_power_residuals(z, u)
    scale = np.max(np.abs(sol.voltage_V * sol.current_A))
    assert np.max(np.abs(res)) < 1e-12 * scale
    se = next(b for b in bg.bonds if b.tail == "Se:V")
    np.testing.assert_allclose(e[se.index] * f[se.index], sol.voltage_V * sol.current_A, atol=1e-12 * scale)
    F = pm.fields(np.vstack([X, sol.voltage_V]))
    for j, r in enumerate(disc.circuit.resistors):
        b = next(b for b in bg.bonds if b.head == f"R:{r.name}")
        np.testing.assert_allclose(e[b.index] * f[b.index], r.R_ohm * F["i_R"][j] ** 2, atol=1e-12 * scale)
    # the beam's springs: effort E I kappa at the curvature nodes
    kappa = disc.beam.curvature_operator @ X[pm.displacements]
    b0 = next(b for b in bg.bonds if b.head == "C:k2")
    np.testing.assert_allclose(e[b0.index], disc.beam.bending_stiffness_N_m2 * kappa[2],
                               rtol=1e-9, atol=1e-12 * np.max(np.abs(e[b0.index])))


def test_dot_export(paper_sheet):
    disc = pa.ActuatorModel(paper_sheet).discretise(3)
    bg = build_bond_graph(disc)
    bg.assign_causality()
    dot = bg.to_dot()
    assert dot.startswith("digraph ") and dot.rstrip().endswith("}")
    assert dot.count("{") == dot.count("}")
    nodes = re.findall(r'^  "([^"]+)" \[label=', dot, flags=re.M)
    assert set(bg.elements) <= set(nodes)
    edges = re.findall(r'^  "([^"]+)" -> "([^"]+)" \[label="(\d+)"', dot, flags=re.M)
    assert len(edges) == len(bg.bonds)
    assert "arrowhead=teelvee" in dot and "arrowtail=tee" in dot        # causal strokes
    assert dot.count("style=dashed") == sum(len(e.modulation) for e in bg.elements.values())
    for line in dot.splitlines():
        assert line.count('"') % 2 == 0, line


def test_word_and_cell_graphs(paper_sheet):
    w = word_bond_graph()
    assert [b.effort for b in w.bonds] == ["E", "u", "sigma A", "F"]
    assert "sigma A / eps_dot" in w.to_dot()
    disc = pa.ActuatorModel(paper_sheet).discretise(5)
    for dom, kinds in (("electrochemical", {"R", "C", "0", "1"}), ("mechanical", {"I", "R", "C", "TF", "0", "1"}),
                       ("coupled", {"MSe", "I", "C", "R"})):
        g = cell_bond_graph(disc, 2, dom)
        assert kinds <= {e.kind for e in g.elements.values()}, dom
        assert all(e.cell == 2 for e in g.elements.values())
    with pytest.raises(ParameterError, match="cell"):
        cell_bond_graph(disc, 7)


def test_cli_bondgraph(tmp_path, capsys):
    dot = tmp_path / "g.dot"
    assert main(["bondgraph", "--preset", "paper-9375x2000x200", "--set", "sheet_resistance_ohm_sq=20",
                 "--cells", "3", "--check", "-o", str(dot)]) == 0
    out = capsys.readouterr().out
    m = re.search(r"A ([0-9.e+-]+), B ([0-9.e+-]+)", out)
    assert m and float(m.group(1)) < 1e-10 and float(m.group(2)) < 1e-10
    assert "derivative causality: none" in out
    assert dot.read_text().startswith("digraph")
    png = tmp_path / "g.png"
    assert main(["bondgraph", "--preset", "paper-9375x2000x200", "--cells", "2", "--port", "tf", "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["bondgraph", "--word", "-o", str(tmp_path / "w.dot")]) == 0
    assert main(["bondgraph", "--preset", "paper-9375x2000x200", "--cells", "4", "--cell", "1",
                 "--domain", "mechanical", "-o", str(tmp_path / "c.dot")]) == 0
    assert main(["bondgraph", "--preset", "paper-9375x2000x200", "-o", str(tmp_path / "g.txt")]) == 2
    assert main(["bondgraph", "-o", str(tmp_path / "g.dot")]) == 2
    err = capsys.readouterr().err
    assert "unsupported file type '.txt'" in err and "--preset" in err


def test_refuses_models_it_cannot_describe(paper):
    disc = pa.ActuatorModel(paper, ("timoshenko",)).discretise(3)
    with pytest.raises(ParameterError, match="Euler-Bernoulli"):
        build_bond_graph(disc)
    with pytest.raises(ParameterError, match="port"):
        build_bond_graph(pa.ActuatorModel(paper).discretise(3), "gy")
