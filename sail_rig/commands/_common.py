"""Helpers shared by the commands: argument checks at the edge, run and calibration files, JSON.

Every value typed on the command line is checked here, by an argparse ``type=``
(so that the check and the help text sit together in ``add_arguments``): a bad
value ends the command with one line, ``sail-rig CMD: error: argument --X: ...``,
and exit status 2, before anything is opened or moved.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import json
import math
import os
import socket
import stat
import tempfile

from sail_rig.errors import UserError

# --------------------------------------------------------------------------- numbers


def _number(text: str, kind):
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                         f"got {text!r}") from None
    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def _range_text(lo, hi, lo_open, hi_open, unit, kind=float) -> str:
    u = f" {unit}" if unit else ""
    if kind is int and not (lo_open or hi_open):
        if lo is not None and hi is not None:
            return f"an integer from {lo} to {hi}{u}"
        return f"an integer {'of at least ' + str(lo) if lo is not None else 'of at most ' + str(hi)}{u}"
    if lo is not None and hi is not None:
        return (f"{'above' if lo_open else 'at least'} {lo:g} and {'below' if hi_open else 'at most'} {hi:g}{u}")
    if lo is not None:
        return f"{'above' if lo_open else 'at least'} {lo:g}{u}"
    return f"{'below' if hi_open else 'at most'} {hi:g}{u}"


def number(lo=None, hi=None, *, lo_open=False, hi_open=False, unit: str = "", kind=float, why: str = ""):
    """An argparse type: a finite number (``kind`` int or float) within [lo, hi] (open ends as
    given); ``why`` is added to the message (e.g. what the limit protects)."""

    def check(text: str):
        v = _number(text, kind)
        bad = ((lo is not None and (v <= lo if lo_open else v < lo))
               or (hi is not None and (v >= hi if hi_open else v > hi)))
        if bad:
            rest = f" ({why})" if why else ""
            raise argparse.ArgumentTypeError(f"must be {_range_text(lo, hi, lo_open, hi_open, unit, kind)}{rest}, "
                                             f"got {text}")
        return v

    check.__name__ = kind.__name__  # argparse names the type in its own messages
    return check


def integer(lo=None, hi=None, **kw):
    return number(lo, hi, kind=int, **kw)


finite = number()
seed = integer(0, 2**32 - 1)
fraction = number(0.0, 1.0)


def text_value(text: str) -> str:
    """Free text stored in a file (a note): no NUL or other control characters but tab."""
    bad = [c for c in text if ord(c) < 32 and c not in "\t"]
    if bad:
        raise argparse.ArgumentTypeError(f"must be plain text, got control character {bad[0]!r}")
    return text


# --------------------------------------------------------------------------- paths


def _folder_problem(folder: str) -> str | None:
    """Why a new file cannot be written in ``folder`` (None if it can): tried, not guessed."""
    if not os.path.exists(folder):
        return f"folder {folder} does not exist"
    if not os.path.isdir(folder):
        return f"{folder} is not a folder"
    try:
        fd, probe = tempfile.mkstemp(prefix=".sail-rig-write-test-", dir=folder)
    except OSError as exc:
        why = "it takes no new files" if exc.errno == errno.ENOENT else exc.strerror  # e.g. /proc
        return f"cannot write in folder {folder} ({why})"
    os.close(fd)
    os.unlink(probe)
    return None


def _special_file(path) -> str | None:
    """What ``path`` is when it exists and is neither a regular file nor a folder (a device, a
    pipe, a socket), else None."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a named pipe"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return None


def output_file(text: str) -> str:
    """An argparse type: a file to write (its folder exists and takes files; not a folder itself,
    nor a device, pipe or socket: outputs are written beside and renamed over, which would replace
    the device node itself). Whether an existing file may be replaced is the command's decision
    (``--overwrite``)."""
    if not text:
        raise argparse.ArgumentTypeError("expected a file name, got ''")
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is a folder; give a file name, e.g. "
                                         f"{os.path.join(text, 'run.h5')}")
    special = _special_file(text)
    if special:
        raise argparse.ArgumentTypeError(f"{text} is {special}, not a file to write; give a file name")
    problem = _folder_problem(os.path.dirname(text) or ".")
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return text


def output_dir(text: str) -> str:
    """An argparse type: a folder to write into (created if missing: its parent must take it)."""
    if not text:
        raise argparse.ArgumentTypeError("expected a folder name, got ''")
    if os.path.exists(text):
        if not os.path.isdir(text):
            raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
        problem = _folder_problem(text)
    else:
        parent = os.path.dirname(os.path.normpath(text)) or "."
        while not os.path.exists(parent):  # makedirs will create the missing ones
            parent = os.path.dirname(parent) or "."
        problem = _folder_problem(parent)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return text


def input_file(text: str) -> str:
    """An argparse type: an existing file to read."""
    if not os.path.exists(text):
        raise argparse.ArgumentTypeError(f"no such file: {text}")
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    special = _special_file(text)
    if special in ("a device", "a socket"):  # /dev/zero would be read without end (a pipe is fine)
        raise argparse.ArgumentTypeError(f"{text} is {special}, not a file")
    if not os.access(text, os.R_OK):
        raise argparse.ArgumentTypeError(f"cannot read {text} (permission denied)")
    return text


def run_file(text: str) -> str:
    """An argparse type: an existing run file to read; a regular file (HDF5 reads by seeking: a pipe,
    <(...) too, failed in two lines of HDF5's, and a named pipe without a writer blocked the open)."""
    text = input_file(text)
    special = _special_file(text)
    if special:
        raise argparse.ArgumentTypeError(f"{text} is {special}; a run file must be a regular file "
                                         "(HDF5 reads it by seeking)")
    return text


def input_dir(text: str) -> str:
    if not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"no such folder: {text}" if not os.path.exists(text)
                                         else f"{text} is not a folder")
    return text


HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def holds_measurements(path) -> bool:
    """True when ``path`` is (or may be) a sail-rig run file: an HDF5 file whose root says
    format = "sail-rig-run", or one that cannot be opened to tell (e.g. left open by a crash)."""
    try:
        with open(path, "rb") as fh:
            if fh.read(8) != HDF5_SIGNATURE:
                return False
    except OSError:
        return False
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as f:
            fmt = f.attrs.get("format")
    except OSError:
        return True
    return (fmt.decode() if isinstance(fmt, bytes) else fmt) == "sail-rig-run"


def _same_file(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def refuse_overwrite(path, overwrite: bool, what: str = "file", inputs=()) -> None:
    """UserError unless ``path`` may be written: a new file, or an existing one with ``overwrite``.
    Never, even with ``overwrite``: one of the command's ``inputs`` (the file it reads), or a run
    file (measured data) replaced by anything but a survey."""
    if not path:
        return
    for src in inputs:
        if src and _same_file(path, src):
            raise UserError(f"{path} is also what this command reads; choose another output name")
    if not os.path.exists(path):
        return
    special = _special_file(path)
    if special:  # written beside and renamed over: the device node itself would be replaced
        raise UserError(f"{path} is {special}, not a file; not replacing it with the {what}, even with "
                        "--overwrite: choose a file name")
    if holds_measurements(path):
        raise UserError(f"{path} is a sail-rig run file (measured data); not replacing it with the {what}, "
                        "even with --overwrite: choose another name")
    if not overwrite:
        raise UserError(f"{path} exists; not overwriting the {what} (use --overwrite)")


def add_overwrite(parser, help_text: str) -> None:
    """``--overwrite`` (one flag name for replacing an output in every command; ``--force`` is
    accepted as a hidden, deprecated alias)."""
    parser.add_argument("--overwrite", action="store_true", help=help_text)
    parser.add_argument("--force", dest="overwrite", action="store_true", help=argparse.SUPPRESS)


# --------------------------------------------------------------------------- network


def host_port(text: str) -> tuple[str, int]:
    """An argparse type: ``HOST:PORT`` to listen on (IPv4 host or name; port 0 lets the system
    choose a free one)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. 127.0.0.1:5020), got {text!r}")
    if not port.isdigit():
        raise argparse.ArgumentTypeError(f"port must be a number from 0 to 65535, got {port!r}")
    p = int(port)
    if not 0 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port must be from 0 to 65535, got {p}")
    host = host.strip("[]") or "127.0.0.1"
    try:
        addr = socket.gethostbyname(host)
    except (OSError, UnicodeError):
        raise argparse.ArgumentTypeError(f"unknown host {host!r} (give an IPv4 address or a name "
                                         "that resolves to one)") from None
    return addr, p


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_can_listen(host: str, port: int) -> None:
    """UserError in one line if ``host:port`` cannot be listened on (in use, not ours, no such address)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(1)
    except OSError as exc:
        why = {errno.EADDRINUSE: "the port is in use by another program",
               errno.EACCES: "permission denied (ports below 1024 need privileges)",
               errno.EADDRNOTAVAIL: "this machine has no such address"}.get(exc.errno, exc.strerror)
        raise UserError(f"cannot listen on {host}:{port}: {why}") from None
    finally:
        s.close()


# --------------------------------------------------------------------------- options given


def given(args) -> set:
    """The destinations of the options the user typed (not defaults); see cli's parser."""
    return set(getattr(args, "_given", ()) or ())


# --------------------------------------------------------------------------- files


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


def dumps(obj) -> str:
    """Strict JSON (NaN and infinities become null)."""
    from sail_rig.calibration import json_clean

    return json.dumps(json_clean(obj), indent=1)


def recorded_on(run) -> str:
    """Which rig recorded a run, for a command's summary ("recorded on the simulated rig (...)")."""
    a = getattr(run, "attrs", {}) or {}
    desc = a.get("rig_description") or a.get("rig_kind")
    if desc:
        return f"recorded on: {desc}"
    sim = a.get("simulated")
    return "recorded on: " + ("a simulated rig" if sim else "a real rig" if sim is not None else
                              "a rig the file does not name")
