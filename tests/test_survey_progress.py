"""The survey's progress line counts retries and suspensions live, as the summary and the run file do."""

import re

import numpy as np

from sail_rig.cli import main
from sail_rig.commands.survey import Progress
from sail_rig.runfile import read_run
from sequences.engine import Event

# Short timeouts keep the test short; six retries make a run of failed attempts on the
# four-line ESP301 poll (each line faulted with probability 0.02) vanishingly rare, so the
# survey finishes and the counts can be compared.
FAST_TIMEOUTS = """
[stage]
driver = "sim"
timeout_s = 0.3
retries = 6
[sensor]
driver = "sim"
timeout_s = 0.3
retries = 6
"""


def test_progress_line_retries_equal_the_run_files_and_the_summary(tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(FAST_TIMEOUTS)
    path = tmp_path / "run.h5"
    rc = main(["survey", "--config", str(cfg), "--wire", "pty", "--fault-rate", "0.02", "--seed", "3",
               "--n", "12", "--rings", "3", "--settle", "0", "--out", str(path)])
    out, err = capsys.readouterr()
    assert rc == 0, out + err
    bars = [line for line in err.splitlines() if line.startswith("[")]
    assert bars, err
    counts = [int(re.search(r"retries (\d+)", b).group(1)) for b in bars]
    assert counts == sorted(counts)  # running totals, shown as they grow
    assert counts[-1] > 0, "the faulty wire produced no retries: the test would prove nothing"
    assert re.search(r"suspensions (\d+)", bars[-1])
    recorded = int(np.sum(read_run(path).extra["retries"]))
    summary = int(re.search(r"(\d+) retries, (\d+) suspensions", out).group(1))
    assert counts[-1] == recorded == summary


def test_progress_shows_the_engines_totals_including_those_after_the_last_point():
    import io

    stream = io.StringIO()
    progress = Progress(stream=stream)
    progress(Event("run_started", n_done=0, n_total=2))
    progress(Event("recorded", 0, n_done=1, n_total=2, retries=2))
    progress(Event("suspended", 1, n_done=1, n_total=2, data={"reason": "dark image"}, retries=2, suspensions=1))
    progress(Event("retry", 1, n_done=1, n_total=2, retries=3, suspensions=1))
    progress(Event("run_finished", None, n_done=1, n_total=2, retries=3, suspensions=1))
    lines = stream.getvalue().splitlines()
    assert "retries 2  suspensions 0" in lines[0]
    assert lines[1] == "suspended at point 1: dark image"
    assert lines[-1].endswith("retries 3  suspensions 1")  # the figures the summary prints
