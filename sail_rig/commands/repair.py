"""``sail-rig repair RUN.h5 [...]``: make run files left open by a crash open everywhere again.

After a crash (``kill -9``, a power cut) HDF5 leaves the run file marked "open for
write", and plain readers (h5py, HDFView, MATLAB, silx) refuse it.  ``repair``
rewrites it clean in place, keeping every complete sample, every group and
attribute, and drops a last sample the writer had not finished.  A file that a
live process is writing is never touched: the command says which process has it.
``survey --resume`` and the first read by sail-rig (calibrate, evaluate, the
window) repair a crashed file too.
"""

from __future__ import annotations

import sys

NAME = "repair"
HELP = "Repair run files a crash left marked open for write (they then open in any HDF5 tool)."
DESCRIPTION = """\
Repair run files a crash (kill -9, a power cut) left marked open for write, which
plain HDF5 readers (h5py, HDFView, MATLAB, silx) then refuse. Each file is rewritten
clean in place: every complete sample, every group and attribute kept; only a last
sample the writer had not finished is dropped. One line per file says what was done
(or "closed cleanly, nothing to repair"). A file a live process is writing is never
touched: the line names the process. A file that is not a run file, or missing, is an
error line; the others are still repaired, and the exit status is then 2.

  sail-rig repair RUN.h5 [MORE.h5 ...]

survey --resume and sail-rig's first read of a crashed file (calibrate, evaluate, the
window) repair it too. The run-file layout: docs/conventions.md.
"""


def add_arguments(parser):
    parser.add_argument("runs", nargs="+", metavar="RUN.h5", help="run file(s) to repair")


def run(args) -> int:
    from sail_rig.errors import RunFileError
    from sail_rig.runrepair import repair

    from ._common import _special_file

    rc = 0
    for path in args.runs:
        special = _special_file(path)
        if special:  # a named pipe would block the open; a device is no run file
            print(f"sail-rig repair: error: {path}: is {special}, not a run file", file=sys.stderr)
            rc = 2
            continue
        try:
            print(repair(path).line())
        except RunFileError as exc:
            print(f"sail-rig repair: error: {exc}", file=sys.stderr)
            rc = 2
    return rc
