"""``sail-rig export RUN.h5 (--csv FILE | --netcdf FILE) [--cal CAL] [--images FILE]``."""

from __future__ import annotations

NAME = "export"
HELP = ("Export a run's samples as a table: CSV (a header line, one row per sample) or netCDF "
        "(xarray, labelled dimensions); peaks and sun angles of the four estimators, errors with --cal.")
DESCRIPTION = """\
Export a run's samples as a table for another tool (a spreadsheet, pandas, MATLAB):
CSV, one header line of column names and one row per complete sample in file order,
or netCDF-4 with labelled dimensions (sample, joint, estimator, peak). Each row has
the sample's joints (commanded and logged), exposure and retries, and for each of the
four peak-position methods (peak, centroid, linear_phase, nlsq) the four peaks in
pixels, the estimated sun direction and whether it is valid (and why not). With
--cal: the calibrated sensor's peaks, the Eq. 51 reference direction and each
method's error; without it, Table 1's sensor and no errors. --images also writes the
images (sample x 256 pixels) as .csv, .nc or .npy. Existing files are kept unless
--overwrite is given; a run file or an input is never replaced.

  sail-rig export RUN.h5 --csv RUN.csv --cal UNIT.cal.json
  sail-rig export RUN.h5 --netcdf RUN.nc --images RUN-images.npy

Every column and variable: docs/conventions.md.
"""


def add_arguments(parser):
    from ._common import add_overwrite, input_file, output_file, run_file

    parser.add_argument("run", metavar="RUN.h5", type=run_file, help="run file to export")
    out = parser.add_mutually_exclusive_group(required=True)
    out.add_argument("--csv", metavar="FILE", type=output_file, help="write the samples as CSV")
    out.add_argument("--netcdf", metavar="FILE", type=output_file,
                     help="write the samples as netCDF-4 (dimensions sample, joint, estimator, peak)")
    parser.add_argument("--cal", metavar="CAL", type=input_file,
                        help="calibration file: peaks and sun angles with the calibrated "
                                                     "sensor, plus the Eq. 51 reference and each method's error "
                                                     "(without it: Table 1's sensor, no errors)")
    parser.add_argument("--images", metavar="FILE", type=output_file,
                        help="also write the images (sample x 256 pixels) to FILE: .csv, .nc or .npy")
    add_overwrite(parser, "overwrite existing output files")


IMAGE_SUFFIXES = (".csv", ".nc", ".npy")


def run(args) -> int:
    import os

    import numpy as np

    from sail_rig.cli import UserError
    from sail_rig.export import build, images_dataset, to_dataset, write_csv, write_images_csv, write_netcdf

    from ._common import load_calibration, load_run, refuse_overwrite

    target = args.csv or args.netcdf
    outputs = [target] + ([args.images] if args.images else [])
    if args.images:
        if os.path.splitext(args.images)[1].lower() not in IMAGE_SUFFIXES:
            raise UserError(f"--images {args.images}: say the format by the name's ending "
                            f"({', '.join(IMAGE_SUFFIXES)})")
        if os.path.abspath(args.images) == os.path.abspath(target):
            raise UserError("--images must name another file than the table")
    for path in outputs:
        refuse_overwrite(path, args.overwrite, "export", inputs=(args.run, args.cal))
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            raise UserError(f"{path}: no such directory {parent}")
    cal = load_calibration(args.cal) if args.cal else None
    run_data = load_run(args.run)
    ex = build(run_data, cal, cal_name=os.path.basename(args.cal) if args.cal else "")
    try:
        if args.csv:
            write_csv(ex, args.csv)
        else:
            write_netcdf(to_dataset(ex), args.netcdf)
        if args.images:
            kind = os.path.splitext(args.images)[1].lower()
            if kind == ".csv":
                write_images_csv(run_data, ex, args.images)
            elif kind == ".nc":
                write_netcdf(images_dataset(run_data, ex), args.images)
            else:
                with open(args.images, "wb") as fh:
                    np.save(fh, run_data.image)
    except OSError as exc:
        raise UserError(f"cannot write the export: {exc}") from None
    n_valid = ", ".join(f"{m} {int(ex.valid[:, j].sum())}" for j, m in enumerate(ex.methods))
    print(f"export: {ex.n} samples of {args.run} to {target}"
          + (f" (images to {args.images})" if args.images else "")
          + f"; valid estimates: {n_valid}; sensor {ex.attrs['sensor_parameters']}")
    return 0
