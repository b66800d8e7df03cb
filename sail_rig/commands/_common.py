"""Helpers shared by the analysis commands (run and calibration files, JSON output)."""

from __future__ import annotations

import json
import os

from sail_rig.cli import UserError


def load_run(path):
    """The run file at ``path``, or a UserError naming it.

    The minimum layout of docs/conventions.md section 8 suffices.
    """
    from sail_rig.runfile import RunFileError, read_run

    try:
        run = read_run(path)
    except RunFileError as exc:
        raise UserError(str(exc)) from None
    if run.n == 0:
        raise UserError(f"{path}: holds no complete samples")
    return run


def load_calibration(path):
    from sail_rig.calibration import CalibrationError, load

    try:
        return load(path)
    except CalibrationError as exc:
        raise UserError(str(exc)) from None


def refuse_overwrite(path, force: bool, what: str = "file") -> None:
    if path and os.path.exists(path) and not force:
        raise UserError(f"{path} exists; not overwriting the {what} (use --force)")


def dumps(obj) -> str:
    """Strict JSON (NaN and infinities become null)."""
    from sail_rig.calibration import json_clean

    return json.dumps(json_clean(obj), indent=1)
