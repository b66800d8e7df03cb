"""``sail-rig calibrate RUN.h5 [--json] [--out CAL]``: fit the 12 parameters of Eq. 51."""

from __future__ import annotations

import sys

from sail_rig.cli import UserError

NAME = "calibrate"
HELP = "Calibrate the 12 sensor and lab parameters (Eq. 51) from a survey run file."
DESCRIPTION = """\
Fit the 12 parameters of Eq. 51 (h, rho_x, rho_y, psi, phi of the sensor; eta1, eta2,
r1_x, r1_y, r2_x, r2_y, r2_z of the mounting and lamp) to a survey: the rms angle
between the sun vector from each image's peaks (Eqs. 4-8) and the one from the logged
joint angles (Eq. 51) is minimised. Between those fits the image model fits the optics
that shape the image (slit half-width, slit separations, the light source's apparent
radius, the slits' relative amplitudes, the background) to the survey's own images;
peaks are estimated again with the calibrated sensor until both settle. Prints the
parameters with standard errors, the residuals, the strongly correlated pairs, the
fitted optics, the error budget of the optics held fixed (glass index, pixel pitch)
and what the survey cannot separate; --out writes the calibration file that evaluate,
report and the window load.

  sail-rig calibrate CAL.h5 --out UNIT.cal.json
  sail-rig calibrate CAL.h5 --zeta-max 45 --fix h,r2_z --json
  sail-rig calibrate CAL.h5 --image-model off      # Table 1's optics, as before the image model

The parameters, their order and the --json format: docs/conventions.md.
"""


def sun_radius(text: str):
    """An argparse type: "fit", or the source's apparent radius in deg, above 0 and below 5."""
    import argparse
    import math

    if text.strip().lower() == "fit":
        return "fit"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'fit' or a radius in deg, got {text!r}") from None
    if not (math.isfinite(v) and 0 < v < 5):
        raise argparse.ArgumentTypeError(f"must be 'fit' or above 0 and below 5 deg, got {text}")
    return v


def add_arguments(parser):
    from sail_rig.calibration import PARAM_NAMES
    from sail_rig.ppe import METHODS

    from ._common import add_overwrite, input_file, integer, number, output_file, run_file

    parser.add_argument("run", metavar="RUN.h5", type=run_file, help="survey run file")
    parser.add_argument("--json", action="store_true", help="print the result as JSON (format: docs/conventions.md)")
    parser.add_argument("--out", metavar="CAL", type=output_file, help="write the calibration file (JSON) here")
    add_overwrite(parser, "replace an existing --out file")
    parser.add_argument("--method", choices=("auto",) + METHODS, default="auto",
                        help="peak-position method of the fit: auto (default) is nlsq until the image model has "
                             "fitted the optics, then nlsq_model with them (nlsq throughout with --image-model "
                             "off); the paper's calibration uses nlsq")
    parser.add_argument("--image-model", choices=("on", "off"), default="on",
                        help="fit the optics that shape the image (w, d_x, d_y, source radius, slit amplitudes, "
                             "background) to the survey's images; off: Table 1's optics (or the prior's)")
    parser.add_argument("--sun-radius", type=sun_radius, default="fit", metavar="fit|DEG",
                        help="apparent radius of the light source: fit it (a lab lamp) or hold it at DEG "
                             "(0.26 for the sun)")
    parser.add_argument("--zeta-max", type=number(0, 90, lo_open=True, unit="deg"), metavar="DEG", default=None,
                        help="use only samples within this boresight angle, deg "
                             "(default: all; the paper's Fig. 11c uses 45)")
    parser.add_argument("--fix", action="append", default=[], metavar="NAME[,NAME]",
                        help=f"hold parameters at their prior values, comma-separated or repeated "
                             f"({', '.join(PARAM_NAMES)}; default: none held)")
    parser.add_argument("--prior", metavar="CAL", type=input_file,
                        help="start from this calibration file, and hold --fix parameters at its values "
                             "(default: Table 1 and the nominal mounting)")
    parser.add_argument("--global-evals", type=integer(0, 1_000_000), default=300, metavar="N",
                        help="evaluations of the global search that seeds the fit")
    parser.add_argument("--local-evals", type=integer(1, 1_000_000), default=400, metavar="N",
                        help="evaluation limit of each local polish")


def run(args) -> int:
    import math

    import numpy as np

    from sail_rig.calibration import PARAM_NAMES, CalibrationError, calibrate, save
    from sail_rig.kinematics import LabParams
    from sail_rig.optics import SensorParams

    from ._common import dumps, load_calibration, load_run, recorded_on, refuse_overwrite

    refuse_overwrite(args.out, args.overwrite, "calibration", inputs=(args.run, args.prior))
    fixed = [n.strip() for item in args.fix for n in item.split(",") if n.strip()]
    if args.fix and not fixed:  # --fix "" (an empty shell variable): held nothing, silently
        raise UserError(f"--fix {args.fix[0]!r} names no parameter (choose from {', '.join(PARAM_NAMES)})")
    unknown = [n for n in fixed if n not in PARAM_NAMES]
    if unknown:
        raise UserError(f"--fix: unknown parameter(s) {', '.join(unknown)} (choose from {', '.join(PARAM_NAMES)})")
    if set(fixed) >= set(PARAM_NAMES):
        raise UserError("--fix holds every one of the 12 parameters fixed: nothing to calibrate "
                        "(leave at least one free)")
    run_data = load_run(args.run)
    base, lab = SensorParams(), LabParams()
    if args.prior:
        prior = load_calibration(args.prior)
        base, lab = prior.sensor, prior.lab
    fit_radius = args.sun_radius == "fit"
    if not fit_radius:
        base = base.replace(xi_max=math.radians(args.sun_radius))
    try:
        cal = calibrate(run_data.joints_deg, run_data.image, base=base, lab=lab, method=args.method,
                        zeta_max_deg=args.zeta_max, fixed=tuple(fixed), weights=run_data.weights,
                        global_evals=args.global_evals, local_evals=args.local_evals, name=args.run,
                        image_model=args.image_model == "on", fit_sun_radius=fit_radius)
    except CalibrationError as exc:
        raise UserError(str(exc)) from None
    except (np.linalg.LinAlgError, FloatingPointError) as exc:  # never a traceback for bad numbers
        prior = f" from the prior {args.prior}" if args.prior else ""
        raise UserError(f"{args.run}: the fit{prior} failed numerically ({exc}); nothing written. "
                        "Check the prior and the run's joint angles and images.") from None
    im = cal.image_model
    if im is not None and not im.get("fitted", True):
        print(f"sail-rig calibrate: the image model was not fitted ({im.get('message')}); optics as the prior",
              file=sys.stderr)
    if not cal.converged:
        raise UserError(f"{args.run}: the fit did not converge ({cal.message}); nothing written. "
                        "Try --local-evals larger, --fix for poorly determined parameters, or check the run.")
    if args.out:
        try:
            save(cal, args.out, force=args.overwrite)
        except (FileExistsError, OSError) as exc:
            raise UserError(str(exc)) from None
    if args.json:
        d = cal.to_dict()
        if args.out:
            d["calibration_file"] = args.out
        print(dumps(d))
    else:
        print(cal.summary())
        print(f"  {recorded_on(run_data)}")
        if args.out:
            print(f"  written to {args.out}")
    return 0
