"""Diagnose (pyactuator.inference.diagnose): find an effect hidden in a measurement and watch the error fall.

A synthetic bench record (pyactuator.inference.synthetic) of the paper's 9375 um sample, scattered 5 %
around the preset, simulated with 40 cells, 5 uA / 0.3 um of noise, 2 s of rest then +/-1.5 V
at 0.1 Hz, carries a hidden electronic leakage through the membrane.  The script compares the
preset with the data (the regions beyond the noise, by drive phase), diagnoses it (baseline
fit of R, C, alpha, then every linear candidate effect ranked by delta BIC; the non-linear
capacitance candidate is left out to keep this a few seconds: `pyactuator diagnose` tries it
too), writes the HTML report and the step plot, adds the effect it found and shows the
error falling to the noise level.
"""

from __future__ import annotations

import json
import sys

from _common import out_dir

import pyactuator as pa
from pyactuator.inference.compare import compare
from pyactuator.inference.diagnose import diagnose
from pyactuator.inference.synthetic import make_measurement
from pyactuator.plotting import save_figure
from pyactuator.plotting.compare import comparison_plot
from pyactuator.plotting.diagnose import steps_plot
from pyactuator.plotting.report import write_report

CANDIDATES = ["leakage", "surface_resistance", "contact_resistance", "ion_diffusion", "strain_lag", "timoshenko",
              "large_deflection"]


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    nominal = pa.preset("paper-9375x2000x200")
    meas = make_measurement(nominal, hidden_effect="leakage", seed=7, duration_s=30.0, sample_rate_Hz=50.0)
    data = out / "diagnose_hidden_leakage.csv"
    meas.to_csv(data)
    meas.source = str(data)
    print(f"wrote {data} (hidden: leakage, R_cc = {float(meas.meta['hidden_leakage_resistance_ohm']):.4g} ohm)")

    # 1. the nominal model against the data
    before = compare(meas, pa.ActuatorModel(nominal))
    print(before.summary())
    save_figure(comparison_plot(before).flat[0].figure, out / "diagnose_compare_nominal.png")

    # 2. which effect is missing?
    d = diagnose(meas, pa.ActuatorModel(nominal), effects=CANDIDATES, steps=2)
    print(d.summary())
    write_report(d, out / "diagnose_report.html")
    save_figure(steps_plot(d)[0].figure, out / "diagnose_steps.png")
    (out / "diagnose.json").write_text(json.dumps(d.to_dict(), indent=2) + "\n", encoding="utf-8")

    # 3. add it: the error falls to the noise
    after = compare(meas, d.chosen.model)
    save_figure(comparison_plot(after).flat[0].figure, out / "diagnose_compare_with_effect.png")
    for c, cc in after.channels.items():
        b = before.channels[c]
        print(f"{c:20s} NRMSE nominal {b.nrmse:.3g} -> fitted baseline {d.baseline.nrmse[pa_label(c)]:.3g} -> "
              f"+ {' + '.join(d.added_effects) or 'nothing'} {cc.nrmse:.3g} (noise / range "
              f"{cc.noise_sigma / (b.rmse / b.nrmse):.3g}); regions beyond the noise: {len(b.regions)} -> "
              f"{len(cc.regions)}")
    print(f"missing effect: {d.missing_effect}; residual explained: {d.residual_explained}")
    print(f"wrote {out / 'diagnose_report.html'}, {out / 'diagnose_steps.png'}, "
          f"{out / 'diagnose_compare_nominal.png'}, {out / 'diagnose_compare_with_effect.png'}")
    return 0 if d.missing_effect == "leakage" and d.residual_explained else 1


def pa_label(channel: str) -> str:
    from pyactuator.inference.compare import channel_label

    return channel_label(channel)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
