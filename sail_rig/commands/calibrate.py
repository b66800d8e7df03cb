"""``sail-rig calibrate RUN.h5 [--json] [--out CAL]``: fit the 12 parameters of Eq. 51."""

from __future__ import annotations

import sys

from sail_rig.cli import UserError

NAME = "calibrate"
HELP = "Calibrate the 12 sensor and lab parameters (Eq. 51) from a survey run file."


def add_arguments(parser):
    from sail_rig.calibration import PARAM_NAMES
    from sail_rig.ppe import METHODS

    parser.add_argument("run", metavar="RUN.h5", help="survey run file")
    parser.add_argument("--json", action="store_true", help="print the result as JSON (CONVENTIONS)")
    parser.add_argument("--out", metavar="CAL", help="write the calibration file (JSON) here")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    parser.add_argument("--method", choices=METHODS, default="nlsq",
                        help="peak-position method (default nlsq, the paper's)")
    parser.add_argument("--image-model", choices=("on", "off"), default="on",
                        help="fit the optics that shape the image (slit width and separations, source radius, "
                             "slit amplitudes, background) to the survey's images (default on; off: Table 1's "
                             "optics, as before)")
    parser.add_argument("--sun-radius", default="fit", metavar="fit|DEG",
                        help="apparent radius of the light source: 'fit' it (a lab lamp; default) or hold it at "
                             "DEG (0.26 for the sun)")
    parser.add_argument("--zeta-max", type=float, metavar="DEG", default=None,
                        help="use only samples within this boresight angle (Fig. 11c: 45)")
    parser.add_argument("--fix", action="append", default=[], metavar="NAME[,NAME]",
                        help=f"hold parameters at their prior values ({', '.join(PARAM_NAMES)})")
    parser.add_argument("--prior", metavar="CAL", help="start from (and hold fixed values of) this calibration")
    parser.add_argument("--global-evals", type=int, default=300, help="evaluations of the global stage")
    parser.add_argument("--local-evals", type=int, default=400, help="evaluation limit of each local polish")


def run(args) -> int:
    import math

    from sail_rig.calibration import PARAM_NAMES, CalibrationError, calibrate, save
    from sail_rig.kinematics import LabParams
    from sail_rig.optics import SensorParams

    from ._common import dumps, load_calibration, load_run, refuse_overwrite

    refuse_overwrite(args.out, args.force, "calibration")
    fixed = [n.strip() for item in args.fix for n in item.split(",") if n.strip()]
    unknown = [n for n in fixed if n not in PARAM_NAMES]
    if unknown:
        raise UserError(f"--fix: unknown parameter(s) {', '.join(unknown)} (choose from {', '.join(PARAM_NAMES)})")
    if args.zeta_max is not None and not 0 < args.zeta_max <= 90:
        raise UserError(f"--zeta-max must be in (0, 90] deg, got {args.zeta_max}")
    fit_radius, radius_deg = True, None
    if str(args.sun_radius).strip().lower() != "fit":
        try:
            radius_deg = float(args.sun_radius)
        except ValueError:
            raise UserError(f"--sun-radius must be 'fit' or a radius in deg, got {args.sun_radius!r}") from None
        if not (math.isfinite(radius_deg) and 0 < radius_deg < 5):
            raise UserError(f"--sun-radius must be in (0, 5) deg, got {args.sun_radius}")
        fit_radius = False
    run_data = load_run(args.run)
    base, lab = SensorParams(), LabParams()
    if args.prior:
        prior = load_calibration(args.prior)
        base, lab = prior.sensor, prior.lab
    if radius_deg is not None:
        base = base.replace(xi_max=math.radians(radius_deg))
    try:
        cal = calibrate(run_data.joints_deg, run_data.image, base=base, lab=lab, method=args.method,
                        zeta_max_deg=args.zeta_max, fixed=tuple(fixed), weights=run_data.weights,
                        global_evals=args.global_evals, local_evals=args.local_evals, name=args.run,
                        image_model=args.image_model == "on", fit_sun_radius=fit_radius)
    except CalibrationError as exc:
        raise UserError(str(exc)) from None
    im = cal.image_model
    if im is not None and not im.get("fitted", True):
        print(f"sail-rig calibrate: the image model was not fitted ({im.get('message')}); optics as the prior",
              file=sys.stderr)
    if not cal.converged:
        raise UserError(f"{args.run}: the fit did not converge ({cal.message}); nothing written. "
                        "Try --local-evals larger, --fix for poorly determined parameters, or check the run.")
    if args.out:
        try:
            save(cal, args.out, force=args.force)
        except (FileExistsError, OSError) as exc:
            raise UserError(str(exc)) from None
    if args.json:
        d = cal.to_dict()
        if args.out:
            d["calibration_file"] = args.out
        print(dumps(d))
    else:
        print(cal.summary())
        if args.out:
            print(f"  written to {args.out}")
    return 0
