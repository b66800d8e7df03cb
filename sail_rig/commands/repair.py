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


def add_arguments(parser):
    parser.add_argument("runs", nargs="+", metavar="RUN.h5", help="run file(s) to repair")


def run(args) -> int:
    from sail_rig.errors import RunFileError
    from sail_rig.runrepair import repair

    rc = 0
    for path in args.runs:
        try:
            print(repair(path).line())
        except RunFileError as exc:
            print(f"sail-rig repair: error: {exc}", file=sys.stderr)
            rc = 2
    return rc
