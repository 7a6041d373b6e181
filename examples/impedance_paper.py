"""Impedance spectrum and displacement frequency response of the paper's 9375 um sample.

What a potentiostat (EIS) and a sine sweep of the displacement would show for the sample of
paper Table 1 with the sheet resistance assumed in the energy figures (20 ohm/sq; the paper
gives none): Nyquist and Bode diagrams of the clamp impedance, Bode diagram of the tip
displacement per volt, 1 mHz .. 1 kHz, N = 20.  Same as
``pyactuator impedance --preset paper-9375x2000x200 --set sheet_resistance_ohm_sq=20 --cells 20
--out impedance_paper.csv --plot impedance_paper.png``.
"""

from __future__ import annotations

import sys

import numpy as np
from _common import out_dir

from pyactuator import preset
from pyactuator.analysis.energy import PAPER_SHEET_RESISTANCE_OHM_SQ
from pyactuator.io.impedance_csv import write_impedance_csv
from pyactuator.plotting import save_figure
from pyactuator.plotting.impedance import impedance_plot
from pyactuator.solvers.frequency import frequency_response, log_frequencies


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=PAPER_SHEET_RESISTANCE_OHM_SQ)
    f = log_frequencies(1e-3, 1e3, 121)
    resp = frequency_response(params, f, cells=20)
    write_impedance_csv(out / "impedance_paper.csv", resp, resp.meta)
    axes = impedance_plot(resp)
    axes[0].figure.suptitle(f"paper sample 9375 x 2000 x 200 um, R_sq = {PAPER_SHEET_RESISTANCE_OHM_SQ:g} ohm/sq "
                            "(assumed), N = 20", fontsize=10)
    path = save_figure(axes[0].figure, out / "impedance_paper.png")
    z, tip = resp.impedance_ohm, resp.tip_per_volt_m_V
    print(f"wrote {path} and {out / 'impedance_paper.csv'}")
    print(f"  |Z|: {abs(z[0]):.4g} ohm at {f[0]:g} Hz, {abs(z[-1]):.4g} ohm at {f[-1]:g} Hz "
          f"(high-frequency limit: the resistive line sqrt(R_s R_t) coth(sqrt(R_s / R_t)))")
    f1 = resp.info["mode_frequencies_Hz"][0]
    k = int(np.argmin(abs(f - f1)))
    print(f"  |tip / V|: {abs(tip[0]) * 1e6:.4g} um/V at {f[0]:g} Hz (static), first beam mode {f1:.4g} Hz: "
          f"{abs(tip[k]) * 1e6:.3g} um/V, phase {resp.tip_phase_deg[k]:.0f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
