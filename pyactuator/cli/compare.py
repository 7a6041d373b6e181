"""Command ``compare``: the model against measurement CSVs, channel by channel, with the regions it misses."""

from __future__ import annotations

import argparse

from pyactuator.cli.common import (
    add_instrument_args,
    add_model_args,
    check_outputs,
    instrument_from_args,
    model_from_args,
    positive_float,
)
from pyactuator.io.jsonout import write_json


def register(sub) -> None:
    """Add the ``compare`` command to the CLI."""
    p = sub.add_parser(
        "compare", help="compare the model with measurements: errors per channel and where they exceed the noise",
        description="Simulate the model with each file's measured voltage (from rest at t = 0; the native solver, "
        "or the non-linear one for non-linear effects) and compare it with every measured channel (current_A, "
        "tip_displacement_m, displacement_m@X): RMSE, NRMSE (RMS residual / measured range), the largest error "
        "with its time and drive phase, the noise level estimated from the data, and the regions where the "
        "smoothed residual leaves the noise band, labelled by drive phase (rest, after switch, plateau). "
        "Exit codes: 0 done, 2 bad input.")
    p.add_argument("files", nargs="+", metavar="DATA.csv", help="measurement CSV file(s) (docs/formats.md)")
    add_model_args(p)
    add_instrument_args(p)
    p.add_argument("--band-sigma", type=positive_float, default=3.0, metavar="Z",
                   help="half-width of the noise band in sigmas of the smoothed residual (default 3)")
    p.add_argument("--plot", metavar="FILE.png", help="plot model vs data with residual panels and the noise band")
    p.add_argument("--json", metavar="FILE", help="write the comparison (metrics and regions) as JSON")
    from pyactuator.cli.fit import add_impedance_args

    add_impedance_args(p)              # impedance spectra: compared through the model's frequency response
    p.set_defaults(func=run_compare)


def run_compare(args: argparse.Namespace) -> int:
    """Compare and print the summary; exit 0."""
    check_outputs(args)
    from pyactuator.cli.fit import read_inputs, write_impedance_plots
    from pyactuator.inference.compare import compare, compare_impedance
    from pyactuator.io.impedance import ImpedanceRecord

    model = model_from_args(args)
    inputs = read_inputs(args.files, args.potentiostat)
    meas = [m for m in inputs if not isinstance(m, ImpedanceRecord)]
    spectra = [m for m in inputs if isinstance(m, ImpedanceRecord)]
    if args.drive_hold is not None and not meas:
        from pyactuator.errors import ParameterError

        raise ParameterError(f"--drive-hold {args.drive_hold}: reads the voltage of time records, and every file is an "
                             "impedance spectrum (drop --drive-hold)")
    cmp = zcmp = None
    if meas:
        cmp = compare(meas, model, args.cells, layout=args.layout, band_sigma=args.band_sigma,
                      drive_hold=args.drive_hold, instrument=instrument_from_args(args))
        print(cmp.summary())
    if spectra:
        zcmp = compare_impedance(spectra, model, args.cells, layout=args.layout,
                                 sensor_time_s=instrument_from_args(args).sensor_time_s)
        print(zcmp.summary())
    if args.json:
        out = cmp.to_dict() if cmp is not None else zcmp.to_dict()
        if cmp is not None and zcmp is not None:
            out["impedance"] = zcmp.to_dict()["impedance"]
        write_json(args.json, out)
        print(f"wrote {args.json}")
    if args.plot:
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.compare import comparison_plot

        if cmp is not None:
            save_figure(comparison_plot(cmp).flat[0].figure, args.plot)
            print(f"wrote {args.plot}")
        for path in write_impedance_plots(model, zcmp.fits if zcmp else [], args.plot, args.cells, args.layout,
                                          alone=cmp is None):
            print(f"wrote {path}")
    return 0
