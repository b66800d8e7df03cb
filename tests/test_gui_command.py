"""``sail-rig gui`` is registered and its options parse."""

from sail_rig.cli import build_parser


def test_gui_command_registered():
    p = build_parser()
    args = p.parse_args(["gui", "--sim"])
    assert args.command == "gui" and args.sim and args.config is None
    args = p.parse_args(["gui", "--config", "rig.toml", "--cal", "c.json"])
    assert args.config == "rig.toml" and args.cal == "c.json" and not args.sim


def test_gui_needs_a_rig(capsys):
    import pytest

    with pytest.raises(SystemExit):
        build_parser().parse_args(["gui"])
    assert "--sim" in capsys.readouterr().err
