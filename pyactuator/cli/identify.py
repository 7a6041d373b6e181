"""Command ``identify rc|coupling|stiffness|damping``: the bench methods of paper section 3."""

from __future__ import annotations

import argparse
import sys

from pyactuator.cli.common import check_outputs
from pyactuator.errors import ParameterError

_HELP = {
    "rc": ("R and C from the clamp current under a square voltage (eq. 3.1)",
           "Fit i(t) = a exp(-t/RC) (+ leakage offset) to every half period of a square-voltage record "
           "(columns time_s, voltage_V, current_A; docs/formats.md) and report the through-thickness "
           "resistance, the capacitance, the leakage resistance when the current does not return to zero, "
           "and whether the current looks like RC charging. --params is optional (only for --out)."),
    "coupling": ("strain-to-charge ratio alpha from charge and tip displacement (eqs. 3.2-3.3)",
                 "Integrate the clamp current to the charge density Q / (L w h), turn the tip displacement into "
                 "the bending strain h v / (L^2 + v^2) (eq. 3.3 as a fraction) and take alpha = d(strain) / "
                 "d(charge density) peak to peak over every half period. Needs the geometry: --params or --preset."),
    "stiffness": ("stiffness k and Young's modulus from a force-displacement ramp (eqs. 3.4-3.5)",
                  "Linear regression F = k v + F0 of a flexure-test CSV (columns displacement_m or _um/_mm, "
                  "force_N or _mN/_uN) with a linearity check, and E = 4 k L^3 / (w h^3). Needs the geometry: "
                  "--params or --preset."),
    "damping": ("decay rate and viscous damping from a free decay of the tip (eqs. 3.6-3.7)",
                "Fit eq. 3.6 (damped cosine) to a free decay of the tip displacement (columns time_s, "
                "tip_displacement_m; no voltage needed) and fit ln|peak| over many peaks (eq. 3.7); with the "
                "parameter set, the damping per length xi = 2 rho A gamma."),
}


def register(sub) -> None:
    """Add the ``identify`` command to the CLI."""
    p = sub.add_parser("identify", help="identify parameters from bench measurements (paper section 3)",
                       description="Identify parameters from bench measurements with the four methods of paper "
                       "section 3: rc (eq. 3.1), coupling (eqs. 3.2-3.3), stiffness (eqs. 3.4-3.5) and damping "
                       "(eqs. 3.6-3.7). Each prints a summary with standard uncertainties and can write JSON, a "
                       "plot and the updated parameter TOML. Exit codes: 0 done, 2 bad input.")
    methods = p.add_subparsers(dest="method", metavar="METHOD")
    methods.required = True
    for name, (short, long) in _HELP.items():
        m = methods.add_parser(name, help=short, description=long)
        m.add_argument("file", metavar="FILE.csv", help="the measurement CSV")
        g = m.add_mutually_exclusive_group(required=name in ("coupling", "stiffness"))
        g.add_argument("--params", metavar="FILE", help="parameter TOML of the sample (geometry, density, ...)")
        g.add_argument("--preset", metavar="NAME", help="built-in parameter set instead of --params")
        m.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                       help="override one parameter, e.g. --set length_m=0.0064 (repeatable)")
        m.add_argument("--json", metavar="FILE", help="write the result as JSON")
        m.add_argument("--plot", metavar="FILE.png", help="plot the data with the fit")
        m.add_argument("--out", metavar="FITTED.toml",
                       help="write the parameter set with the identified values (needs --params or --preset)")
        if name == "rc":
            m.add_argument("--leakage", choices=["auto", "yes", "no"], default="auto",
                           help="fit a leakage offset: auto (keep it when significant, default), yes, no")
        if name == "coupling":
            m.add_argument("--strain", choices=["arc", "linear"], default="arc",
                           help="bending strain: arc = eq. 3.3, h v/(L^2+v^2) (default); linear = h v/L^2")
        if name == "stiffness":
            m.add_argument("--load-position", type=float, metavar="M",
                           help="distance from the clamp to the probe [m] (default: the sample length)")
            m.add_argument("--no-intercept", action="store_true", help="force F = k v (no contact offset)")
        if name == "damping":
            m.add_argument("--method", dest="fit_method", choices=["cosine", "peaks"], default="cosine",
                           help="estimate: cosine = least-squares eq. 3.6 (default); peaks = ln|peak| line (eq. 3.7)")
            m.add_argument("--start", type=float, metavar="S", help="start of the free decay [s] (default: "
                           "the largest excursion)")
        m.set_defaults(func=run_identify)


def _params(args):
    if not (args.params or args.preset):
        return None
    from pyactuator.cli.common import params_from_args

    return params_from_args(args)


def run_identify(args: argparse.Namespace) -> int:
    """Run one bench method on a file; print, and write JSON / plot / TOML as asked."""
    from pyactuator.inference import identify as idf
    from pyactuator.io.measurement import read_force_displacement, read_measurement

    check_outputs(args, ("out", "json", "plot"), suffixes={"out": (".toml",)})
    params = _params(args)
    if args.out and params is None:
        raise ParameterError("--out needs the parameter set to update: give --params FILE or --preset NAME")
    if args.method == "rc":
        leak = {"auto": "auto", "yes": True, "no": False}[args.leakage]
        result = idf.identify_rc(read_measurement(args.file), leakage=leak)
    elif args.method == "coupling":
        result = idf.identify_coupling(read_measurement(args.file), params, strain=args.strain)
    elif args.method == "stiffness":
        result = idf.identify_stiffness(read_force_displacement(args.file), geometry=params,
                                        load_position_m=args.load_position, fit_intercept=not args.no_intercept)
    else:
        meas = read_measurement(args.file, require_voltage=False)
        result = idf.identify_damping(meas, params, start_s=args.start, method=args.fit_method)
    print(result.summary())
    if args.json:
        from pyactuator.io.jsonout import write_json

        write_json(args.json, result.to_dict())
        print(f"wrote {args.json}")
    if args.plot:
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.identify import plot_identification

        save_figure(plot_identification(result)[0].figure, args.plot)
        print(f"wrote {args.plot}")
    if args.out:
        from pyactuator.model.parameters import save_parameters

        values = result.parameters()
        if not values:
            print("nothing identified to write (no parameter value)", file=sys.stderr)
        save_parameters(params.replace(**values), args.out)
        print(f"wrote {args.out} ({', '.join(f'{k} = {v:.6g}' for k, v in values.items())})")
    return 0
