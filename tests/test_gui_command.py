"""``sail-rig gui`` is registered and its options parse."""

from sail_rig.cli import build_parser


def test_gui_command_registered(tmp_path, monkeypatch):
    p = build_parser()
    args = p.parse_args(["gui", "--sim"])
    assert args.command == "gui" and args.sim and args.config is None
    monkeypatch.chdir(tmp_path)  # the paths are checked as they are parsed: they must exist
    (tmp_path / "rig.toml").write_text("")
    (tmp_path / "c.json").write_text("{}")
    args = p.parse_args(["gui", "--config", "rig.toml", "--cal", "c.json"])
    assert args.config == "rig.toml" and args.cal == "c.json" and not args.sim


def test_gui_needs_a_rig(capsys):
    import pytest

    with pytest.raises(SystemExit):
        build_parser().parse_args(["gui"])
    assert "--sim" in capsys.readouterr().err


def test_gui_command_starts_and_ctrl_c_closes_it(tmp_path):
    """The real entry point: ``python -m sail_rig gui --sim`` runs, and SIGINT ends it cleanly."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen", "PYTHONPATH": str(root)}
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "gui", "--sim", "--dir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=tmp_path)
    try:
        first = proc.stdout.readline()  # printed once the window is shown
        assert first.startswith("sail-rig gui: simulated rig"), first
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
        assert "closed, stage stopped" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
