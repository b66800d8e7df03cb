"""What this computer remembers about the table's reference between sail-rig processes.

An ESP301 cannot be asked whether its axes were homed since it powered up
(docs/protocols.md section 2), and every sail-rig command is a process of its own.
So, for each real stage (driver and port), a small JSON file records how the
last process left it: which motors were on, which axes were referenced
(homed, or taken as referenced by the operator), where they stood, and
whether this computer saw the controller lose its positions.  When the next
process opens the stage:

- an axis counts as referenced only if it was referenced, its motor was on
  when the last process left and is on now, and it stands where it was left
  (a controller that was power-cycled has its motors off: the claim lapses;
  turning the motors off by hand lapses it too, since a power cycle while
  they are off could not be told from the wire);
- an axis whose motor was left on and is found off lost its position (a
  power cycle while no sail-rig ran): ``position_lost`` until homed.

The files live in ``$SAIL_RIG_STATE_DIR`` (default
``$XDG_STATE_HOME/sail-rig``, i.e. ``~/.local/state/sail-rig``).  Simulated
stages have no memory here: a new simulated world stands at its reference.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger("sail_rig.reference")
REAL_DRIVERS = ("esp301", "modbus")


def state_dir() -> Path:
    d = os.environ.get("SAIL_RIG_STATE_DIR")
    if d:
        return Path(d)
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "sail-rig"


def ledger_path(stage_config) -> Path | None:
    """The memory file of a real stage, or None (simulated stages have none)."""
    if stage_config.driver not in REAL_DRIVERS or not stage_config.port:
        return None
    key = hashlib.sha1(f"{stage_config.driver}|{stage_config.port}".encode()).hexdigest()[:16]
    return state_dir() / f"stage-{key}.json"


def _load(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def remember(stage, stage_config) -> None:
    """Write how this process leaves the stage (best effort: a link that fails writes nothing)."""
    path = ledger_path(stage_config)
    if path is None:
        return
    try:
        states = stage.motor_state()
        actual = [float(v) for v in stage.actual_deg()]
    except Exception as exc:  # the link failed: the memory cannot be trusted any more
        log.info("stage memory %s not updated: %s", path, exc)
        try:
            path.unlink()
        except OSError:
            pass
        return
    entry = {"driver": stage_config.driver, "port": stage_config.port, "time": time.time(),
             "axes": [s.axis for s in states], "enabled": [s.enabled for s in states],
             "referenced": [s.referenced for s in states], "lost": [s.position_lost for s in states],
             "actual_deg": actual}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(entry))
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("cannot write the stage memory %s: %s", path, exc)


def recall(stage, stage_config) -> list[str]:
    """Apply the memory to a stage just opened; returns notes for the operator."""
    path = ledger_path(stage_config)
    entry = _load(path) if path is not None else None
    if not entry or entry.get("axes") != list(stage.names):
        return []
    states = stage.motor_state()
    actual = np.asarray(stage.actual_deg(), dtype=float)
    tol = max(float(getattr(stage_config, "position_tolerance_deg", 0.05)), 0.01)
    keep, cycled, still = [], [], []
    for i, s in enumerate(states):
        was_on, ref = bool(entry["enabled"][i]), bool(entry["referenced"][i])
        if was_on and not s.enabled:
            cycled.append(s.axis)
        elif entry["lost"][i] and not s.referenced:
            still.append(s.axis)
        elif ref and was_on and s.enabled and abs(actual[i] - float(entry["actual_deg"][i])) <= tol:
            keep.append(s.axis)
    notes = []
    if keep:
        stage.mark_referenced(keep)
        notes.append(f"axes {', '.join(keep)} referenced (homed earlier; motors on since, positions as left)")
    if cycled and hasattr(stage, "mark_lost"):
        stage.mark_lost(cycled)
        notes.append(f"axes {', '.join(cycled)}: positions lost since the last session (motors found off that "
                     "were left on: a power cycle?); home them")
    if still and hasattr(stage, "mark_lost"):
        stage.mark_lost(still)
        notes.append(f"axes {', '.join(still)}: positions lost (an earlier session saw the controller restart) "
                     "and not homed since; home them")
    return notes


# --------------------------------------------------------------------------- runs and their reference
FRAME_HOME, FRAME_POWER_UP = "home", "power-up"


def run_reference_attrs(stage) -> dict:
    """What a new run file records about the stage's reference (``--resume`` reads it back)."""
    try:
        states = stage.motor_state()
        ident = stage.identify()
    except Exception as exc:  # metadata: never worth losing a run over
        return {"stage_reference": "unknown", "stage_id": f"(failed: {exc})"}
    ref = [bool(s.referenced) for s in states]
    return {"stage_id": ident, "stage_referenced": json.dumps(ref),
            "stage_reference": FRAME_HOME if all(ref) else FRAME_POWER_UP,
            "stage_positions_lost": ""}


def positions_lost_attr(message: str, point: int | None) -> str:
    return json.dumps({"time": time.time(), "point": point, "message": message})


class ReferenceRefused(Exception):
    """A resume that would move on positions that may be lost: the message says what to do;
    ``why`` what was found, ``frame`` what the run's positions count from ("home", "power-up")."""

    def __init__(self, message: str, why: str = "", frame: str = ""):
        super().__init__(message)
        self.why = why
        self.frame = frame


@dataclass(frozen=True)
class ResumePlan:
    action: str  # "continue", "home", "assume"
    why: str  # what was found (empty when nothing was lost)


def plan_resume(stage, attrs: dict, n_recorded: int, *, home: bool, assume: bool, path="RUN.h5",
                stage_cmd: str = "sail-rig stage --config RIG.toml") -> ResumePlan:
    """How a run can go on without moving on lost positions; nothing moves here.

    Lost when the run file says so (a survey stopped by ``PositionLost``), when the stage says so
    (this process saw it, or ``recall`` found motors off that were left on), or when every motor is off
    and every axis reads 0 (a controller just powered up).  Then the recorded points are in a frame the
    controller no longer counts from: a run recorded after a home continues once the axes are homed
    again (now, or ``--home``); one counted from the power-up position cannot be brought back by a home,
    only by the operator's word (``--assume-referenced``).
    """
    if assume:
        return ResumePlan("assume", "--assume-referenced")
    if n_recorded == 0:
        return ResumePlan("home" if home else "continue", "")
    marker = attrs.get("stage_positions_lost") or ""
    states = stage.motor_state()
    reasons = []
    if marker:
        try:
            m = json.loads(marker)
            reasons.append(f"the survey stopped at point {m.get('point')}: {m.get('message', '')}".rstrip(": "))
        except ValueError:
            reasons.append("the run file says so")
    if any(s.position_lost for s in states):
        reasons.append("the stage says its positions were lost and not homed since")
    if not all(s.referenced for s in states) and all(not s.enabled for s in states):
        actual = np.asarray(stage.actual_deg(), dtype=float)
        if np.all(np.abs(actual) < 1e-3):
            reasons.append("every motor is off and every axis reads 0, as after a power-up")
    if not reasons:
        return ResumePlan("home" if home else "continue", "")
    why = "; ".join(reasons)
    frame = attrs.get("stage_reference", "unknown")
    if frame == FRAME_HOME:
        if all(s.referenced for s in states):
            return ResumePlan("continue", why + "; homed since")
        if home:
            return ResumePlan("home", why)
        raise ReferenceRefused(
            f"positions may be lost ({why}): the {n_recorded} points recorded count from the stage's home, so "
            f"home the axes first: `sail-rig survey --resume {path} --home` (or `{stage_cmd} home --enable`, then "
            f"--resume), or, if they stand where they were, `--assume-referenced`; nothing moved", why, frame)
    raise ReferenceRefused(
        f"positions may be lost ({why}): the {n_recorded} points recorded count from where the table stood at "
        f"power-up (the run was not started after a home), so a home cannot bring that frame back.  If the "
        f"table stands at that zero again, say `--assume-referenced`; otherwise start a new run (after "
        f"`{stage_cmd} home --enable`, so that it can be resumed after a power cycle); nothing moved", why, frame)


def rereference(rig, action: str, why: str = "", writer=None, *, say=print, words=None) -> None:
    """Home, or take the axes as referenced, before a run (re)starts; nothing happens for "continue".

    ``action``: "home" | "assume" | "continue" (a ``ResumePlan.action``, or what a new run asked
    for); ``why``: what ``plan_resume`` found lost ("" when nothing).  A run file whose positions
    were lost (``writer`` open) is told how they were found again (``stage_rereferenced``), and its
    lost-positions marker is cleared.  ``say`` prints each line; ``words`` names the operator's
    choice in them (the command line's ``--home`` / ``--assume-referenced``, the window's buttons).
    Shared by ``sail-rig survey`` and the window.
    """
    words = {"home": "--home", "assume": "--assume-referenced", **(words or {})}
    if why:
        say(f"resume: positions may have been lost ({why})")
    if action == "assume":
        rig.stage.mark_referenced()
        say(f"the axes are taken as referenced ({words['assume']}): the run goes on from the positions the "
            "controller reads")
    elif action == "home":
        done = rig.enable_motors(words["home"])
        if done:
            say(done)
        say(f"homing every axis ({words['home']})...")
        rig.stage.home().wait(None)
        say("homed: every axis referenced")
    if writer is not None and why:
        how = {"home": f"homed ({words['home']})", "assume": words["assume"]}.get(
            action, "homed since (the stage says every axis is referenced)")
        writer.set_attrs(stage_positions_lost="", stage_rereferenced=json.dumps(
            {"time": time.time(), "how": how, "why": why}))
