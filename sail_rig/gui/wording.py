"""Messages for an operator: plain words, what to click, no class names or command-line hints."""

from __future__ import annotations

import re
from pathlib import Path

# "DeviceError: ...", "SensorTimeout at point 5: ..." (the engine's and drivers' report forms)
_CLASS_PREFIX = re.compile(r"^(?:[A-Za-z_][\w.]*\.)?[A-Z][A-Za-z0-9]*(?:Error|Timeout|Gone|Exception|Answering|"
                           r"Cancelled|Fault|Refused|Busy|Lost|Locked)\b:?\s*")
_HINTS = [  # command-line hints of the core's messages, and what the window offers instead
    (re.compile(r"\s*\(use --resume to continue it, or choose another name\)"),
     ": choose it in the Runs tab and click Resume, or start a new survey (it gets a new name)"),
    (re.compile(r";?\s*continue (?:it )?with:?\s*sail-rig survey --resume \S+"),
     "; Resume in the Survey box continues it"),
    (re.compile(r"\s*\(?(?:use|give|pass|with) --[a-z][\w-]*[^;)]*\)?"), ""),
    (re.compile(r"\s*sail-rig [a-z]+ [^;]*--[a-z][^;]*"), ""),
]


def _window_hints() -> list[tuple[str, str]]:
    """The drivers' command-line hints and what to click in the window instead."""
    try:
        from drivers.errors import NotReadyError, PositionLost
    except ImportError:  # pragma: no cover
        return []
    return [(NotReadyError.HINT, "click Motors on in the Stage box first"),
            (PositionLost.HINT, "click Home in the Stage box (or Mark referenced if the axes stand where they were)")]


def plain(text: str) -> str:
    """``text`` without a leading exception class name or a command-line hint."""
    t = str(text).strip()
    for hint, instead in _window_hints():
        t = t.replace(hint, instead)
    m = _CLASS_PREFIX.match(t)
    if m:
        t = t[m.end():]
        if t.startswith("at point"):
            t = "point" + t[len("at point"):]
    for rx, repl in _HINTS:
        t = rx.sub(repl, t)
    return t.strip() or str(text)


def describe_error(exc: BaseException) -> str:
    """One line for the status bar: the error's own words (they name the device, file and limit)."""
    from drivers.errors import DeviceError
    from sail_rig.errors import RunFileLocked, UserError

    if isinstance(exc, RunFileLocked):
        name = Path(exc.path).name
        who = exc.holder.describe() if exc.holder is not None else "another process"
        return (f"{name} is in use: {who} is writing it. Refused: a second writer would lose points. "
                "Wait for it to finish, or stop it there; then Resume continues the run here")
    if isinstance(exc, (UserError, DeviceError, ValueError, TimeoutError)):
        return plain(str(exc)) or "the device did not answer"
    if isinstance(exc, PermissionError):
        return f"no permission to write {exc.filename or 'the file'}: choose another folder"
    if isinstance(exc, FileNotFoundError):
        return f"{exc.filename or 'the file'} does not exist (or its folder does not)"
    if isinstance(exc, OSError):
        return plain(exc.strerror or str(exc)) + (f": {exc.filename}" if exc.filename else "")
    return f"unexpected error ({plain(str(exc)) or type(exc).__name__}); details in the Messages tab"


# ----------------------------------------------------------------------------- pre-flight checks
_BACKTICKED = re.compile(r"`[^`]*`")
_CHECK_ADVICE = {  # (device, check, status) -> what to do in the window
    ("stage", "motors", "FAIL"): "click Motors on in the Stage box (or set [stage] enable_on_connect = true in "
                                 "the rig file, and every survey turns them on)",
    ("stage", "alarms", "FAIL"): "remove the cause, then click Clear alarm in the Stage box",
    ("stage", "reference", "FAIL"): "click Home in the Stage box (or tick 'home first'); Mark referenced… only if "
                                    "the axes stand exactly where they were",
    ("stage", "reference", "warn"): "tick 'home first' (or click Home) so that the run can be resumed after a "
                                    "power cycle",
    ("stage", "limits", "FAIL"): "the stage holds other software limits than the rig file: close the window and "
                                 "open it again with the rig file",
    ("stage", "units", "FAIL"): "set those axes' units to degrees on the controller (nSN 7), then Start again",
    ("stage", "link", "FAIL"): "check the stage's cable and power, then Start again",
    ("sensor", "link", "FAIL"): "check the sensor's cable and power, then Start again",
    ("sensor", "lamp", "warn"): "",
}


def check_text(check) -> str:
    """A ``sail_rig.preflight.Check`` as the window says it: what was found, then what to click or
    fix (the command-line hints of ``sail-rig check`` become the window's buttons)."""
    detail = str(check.detail)
    key = (check.device, check.name, check.status)
    advice = _CHECK_ADVICE.get(key)
    if advice is not None:
        # what was found, without the command line's remedy (it follows a ';' or ': home them')
        found = detail
        for cut in ("; turn them on", "; clear the cause", ": home them", " (positions count from"):
            k = found.find(cut)
            if k >= 0:
                found = found[:k]
        found = plain(_BACKTICKED.sub("", found)).strip(" ;:,")
        if found.startswith("off: "):
            found = "off on " + found[5:]
        text = f"{check.device} {check.name}: {found}"
        return f"{text} — {advice}" if advice else text
    found = _BACKTICKED.sub("", detail)
    found = re.sub(r"\s*,?\s*or\s*\)", ")", found)
    found = re.sub(r"\(\s*,?\s*", "(", found)
    text = f"{check.device} {check.name}: {plain(found).strip(' ;:,')}"
    return f"{text} — {advice}" if advice else text
