"""Hostile input found by the qa round: each case one line on stderr, a non-zero exit, no traceback,
nothing measured lost.  One test per bug fixed (docs: /work/notes/qa.md)."""

import argparse
from pathlib import Path

import pytest

from sail_rig.cli import main


def one_line(capsys, expect):
    out, err = capsys.readouterr()
    assert err.endswith("\n") and err.count("\n") == 1 and "Traceback" not in err, err
    assert expect in err, err
    return err


def test_demo_overwrite_replaces_every_file_its_steps_write(tmp_path):
    # `sail-rig demo --overwrite` failed at its export step: the CSV was not among the files it replaced.
    from sail_rig.commands.demo import OUTPUTS, demo_steps, prepare_folder

    args = argparse.Namespace(n=40, seed=1, paper_model=False, unit_seed=None, no_report=False)
    written = set()
    for _, argv in demo_steps(tmp_path, args):
        for flag in ("--out", "--csv"):
            if flag in argv:
                written.add(Path(argv[argv.index(flag) + 1]).name)
    assert written == set(OUTPUTS)
    prepare_folder(tmp_path, overwrite=False)
    for name in OUTPUTS:
        (tmp_path / name).write_text("earlier demo")
    prepare_folder(tmp_path, overwrite=True)
    assert not any((tmp_path / name).exists() for name in OUTPUTS)
