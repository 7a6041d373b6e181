"""Independent closed-form impedance of a trilayer bender's electrodes, with noise.

Shares no code with pyactuator (it never imports it); see README.md beside this file
("Impedance spectra").  The electrodes and the membrane between them form a finite RC
transmission line of length L, open at the free end, fed at the clamp through a contact
resistance (the paper's sections 2.1 and 4.1, its eqs. 2.1-2.2 read as a continuum):

    z   = 2 R_sq / w                                      series resistance per length [ohm/m]
    y   = w / (rho_e + 1 / (g + 1 / (rho_i + 1/(j omega c))))   shunt admittance per length [S/m]
    Z   = R_c + sqrt(z / y) coth(L sqrt(z y))             at the clamp [ohm]

with the quantities per electrode area (the paper's units): sheet resistance R_sq [ohm/sq] of
each electrode, double-layer capacitance c [F/m^2], area-specific resistance through the
electrodes rho_e and through the membrane rho_i [ohm m^2], leakage conductance g [S/m^2]
through the membrane in parallel with (rho_i + capacitor); sample width w and length L [m].
Without sheet resistance the limit is Z = R_c + 1 / (y L).

Noise model ("proportional complex noise"): every component gets independent Gaussian noise
of a fixed fraction of the modulus, Z_k + eps |Z_k| (n1 + j n2), n ~ N(0, 1).

Run ``python impedance_closed_form.py --out impedance`` to rewrite the stored spectra.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Sample:
    """A bender's electrical make-up in per-area units (SI); see the module docstring."""

    length_m: float = 9.375e-3
    width_m: float = 2.0e-3
    sheet_resistance_ohm_sq: float = 0.0
    capacitance_F_m2: float = 2.09e-3 / (9.375e-3 * 2.0e-3)
    electrode_resistance_ohm_m2: float = 0.0
    ionic_resistance_ohm_m2: float = 645.0 * 9.375e-3 * 2.0e-3
    leakage_conductance_S_m2: float = 0.0
    contact_resistance_ohm: float = 0.0

    @property
    def area_m2(self) -> float:
        """Electrode area w L [m^2]."""
        return self.length_m * self.width_m

    def whole_sample(self) -> dict:
        """The same sample in whole-sample quantities (the keys of a pyactuator parameter file)."""
        a = self.area_m2
        g = self.leakage_conductance_S_m2
        return {
            "through_resistance_ohm": (self.electrode_resistance_ohm_m2 + self.ionic_resistance_ohm_m2) / a,
            "electrode_through_resistance_ohm": self.electrode_resistance_ohm_m2 / a,
            "capacitance_F": self.capacitance_F_m2 * a,
            "sheet_resistance_ohm_sq": self.sheet_resistance_ohm_sq,
            "leakage_resistance_ohm": math.inf if g == 0 else 1.0 / (g * a),
            "contact_resistance_ohm": self.contact_resistance_ohm,
        }


def sample_from_whole(length_m: float, width_m: float, through_resistance_ohm: float, capacitance_F: float,
                      sheet_resistance_ohm_sq: float = 0.0, leakage_resistance_ohm: float = math.inf,
                      contact_resistance_ohm: float = 0.0, electrode_through_resistance_ohm: float = 0.0) -> Sample:
    """A :class:`Sample` from whole-sample quantities (the inverse of :meth:`Sample.whole_sample`)."""
    a = length_m * width_m
    return Sample(length_m, width_m, sheet_resistance_ohm_sq, capacitance_F / a,
                  electrode_through_resistance_ohm * a, (through_resistance_ohm - electrode_through_resistance_ohm) * a,
                  0.0 if math.isinf(leakage_resistance_ohm) else 1.0 / (leakage_resistance_ohm * a),
                  contact_resistance_ohm)


def shunt_admittance_S_m(s: Sample, omega: np.ndarray) -> np.ndarray:
    """y(omega): admittance per unit length between the electrodes [S/m]."""
    jwc = 1j * omega * s.capacitance_F_m2
    inner = 1.0 / (s.ionic_resistance_ohm_m2 + 1.0 / jwc)          # rho_i in series with the capacitor
    per_area = 1.0 / (s.electrode_resistance_ohm_m2 + 1.0 / (s.leakage_conductance_S_m2 + inner))
    return s.width_m * per_area


def impedance_ohm(s: Sample, frequency_Hz: np.ndarray) -> np.ndarray:
    """Z(f) at the clamp [ohm] of the finite transmission line (module docstring)."""
    omega = 2.0 * np.pi * np.asarray(frequency_Hz, dtype=float)
    y = shunt_admittance_S_m(s, omega)
    z = 2.0 * s.sheet_resistance_ohm_sq / s.width_m
    if z == 0.0:
        return s.contact_resistance_ohm + 1.0 / (y * s.length_m)
    gamma = np.sqrt(z * y)                   # principal root: Re > 0 since Re y > 0
    x = s.length_m * gamma
    e = np.exp(-2.0 * x)
    coth = (1.0 + e) / (1.0 - e)             # stable for large |x|
    return s.contact_resistance_ohm + np.sqrt(z / y) * coth


def log_frequencies(fmin_Hz: float, fmax_Hz: float, per_decade: int) -> np.ndarray:
    """Log-spaced frequencies from fmax down to fmin (a potentiostat's sweep order) [Hz]."""
    n = int(round(per_decade * math.log10(fmax_Hz / fmin_Hz))) + 1
    return np.logspace(math.log10(fmax_Hz), math.log10(fmin_Hz), n)


def with_noise(z: np.ndarray, relative: float, seed: int) -> np.ndarray:
    """Z + relative |Z| (n1 + j n2) with independent standard normal n1, n2 (seeded)."""
    rng = np.random.default_rng(seed)
    n = rng.standard_normal((2, z.size))
    return z + relative * np.abs(z) * (n[0] + 1j * n[1])


def write_csv(path: Path, f_Hz: np.ndarray, z: np.ndarray, meta: dict) -> Path:
    """The impedance CSV (``# key = value`` lines, frequency_Hz, z_real_ohm, z_imag_ohm; repr floats)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"# {k} = {v}" for k, v in meta.items()] + ["frequency_Hz,z_real_ohm,z_imag_ohm"]
    lines += [f"{float(f)!r},{float(v.real)!r},{float(v.imag)!r}" for f, v in zip(f_Hz, z)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


#: The stored spectra: name -> (sample, fmin, fmax, points per decade, relative noise, seed).
CASES = {
    # sheet resistance large enough for a 45-degree stretch, leakage (finite DC limit), contact
    "tline_sheet_leak_contact": (sample_from_whole(9.375e-3, 2.0e-3, 60.0, 2.09e-3, sheet_resistance_ohm_sq=100.0,
                                                   leakage_resistance_ohm=5000.0, contact_resistance_ohm=15.0),
                                 1e-3, 100.0, 8, 0.005, 0),
    # no sheet resistance: R_c + (R_cc || (R_t + C)), the paper's sample with leakage 10 R_t
    "rc_leak_contact": (sample_from_whole(9.375e-3, 2.0e-3, 645.0, 2.09e-3, leakage_resistance_ohm=6450.0,
                                          contact_resistance_ohm=15.0),
                        1e-3, 1e3, 6, 0.005, 1),
}


def case_spectrum(name: str, noise: bool = True) -> tuple[np.ndarray, np.ndarray, dict]:
    """(frequency_Hz, Z, metadata) of a stored case, with or without its noise."""
    s, fmin, fmax, per_decade, rel, seed = CASES[name]
    f = log_frequencies(fmin, fmax, per_decade)
    z = impedance_ohm(s, f)
    meta = {"generator": "tests/independent/impedance_closed_form.py (shares no code with pyactuator)",
            "case": name}
    meta.update({f"truth.{k}": repr(v) for k, v in asdict(s).items()})
    meta.update({f"truth.whole.{k}": repr(v) for k, v in s.whole_sample().items()})
    if noise:
        z = with_noise(z, rel, seed)
        meta["noise"] = f"proportional complex: {rel!r} |Z| per component, seed {seed}"
    else:
        meta["noise"] = "none"
    return f, z, meta


def main(argv=None) -> int:
    """Write every case of :data:`CASES` as ``<out>/<case>.csv``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "impedance")
    args = ap.parse_args(argv)
    for name in CASES:
        f, z, meta = case_spectrum(name)
        print(write_csv(args.out / f"{name}.csv", f, z, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
