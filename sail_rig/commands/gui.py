"""``sail-rig gui``: the operator's window."""

from __future__ import annotations

NAME = "gui"
HELP = "The operator's window: live image, stage, survey, results."
DESCRIPTION = """\
The operator's window. Live tab: the sensor's image with its peaks and the estimated
sun; the stage (jog, move, home, motors, Stop, ABORT); the survey (order, planned
duration, start, pause, resume, abort; progress, retries) and its sky map. Start
runs the checks of sail-rig check first; Resume goes the way of survey --resume
(after lost positions it asks: home, or assume referenced). Results tab: open a run
file (also one a survey is still writing), calibrate, see parameters, residuals and
the run's sky map. Runs tab: resume, edit a run's note. Messages tab: faults,
retries, suspensions.

Esc stops the stage; F12 or Ctrl+Shift+A aborts. Closing the window during a survey
aborts it, stops the table and closes the run file (sail-rig survey --resume
continues it).

  sail-rig gui --sim
  sail-rig gui --config rig.toml --cal UNIT.cal.json --run RUN.h5
"""


def add_arguments(parser):
    from ._common import input_dir, input_file, run_file

    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="the simulated rig (in process, moving in real time)")
    src.add_argument("--config", metavar="RIG.toml", type=input_file, help="rig configuration file")
    parser.add_argument("--wire", choices=("pty", "tcp"), default=None,
                        help="with --sim: run the real drivers against the wire-level emulators (default: in process)")
    parser.add_argument("--cal", metavar="CAL.json", default=None, type=input_file,
                        help="a calibration file to use from the start")
    parser.add_argument("--run", metavar="RUN.h5", default=None, type=run_file,
                        help="open this run file in the Results tab")
    parser.add_argument("--dir", default=None, type=input_dir,
                        help="folder for new run files (default: the one used last, else .)")


def install_sigint(app, window):
    """Ctrl-C in the terminal closes the window cleanly (survey aborted, stage stopped)."""
    import signal

    from PySide6 import QtCore

    signal.signal(signal.SIGINT, lambda *_: QtCore.QTimer.singleShot(0, window.force_close))
    # Let the Python interpreter run its signal handlers while Qt's loop is idle.
    t = QtCore.QTimer(window)
    t.timeout.connect(lambda: None)
    t.start(200)
    return t


def run(args) -> int:
    import sys

    from drivers.errors import DeviceError
    from sail_rig.cli import UserError
    from sail_rig.config import load_config, sim_config
    from sail_rig.session import RigOptions, open_session_rig

    from sail_rig.gui.qtcheck import problem

    why = problem()  # before Qt is imported: name missing libraries, never abort in Qt
    if why:
        raise UserError(why)
    try:
        from PySide6 import QtWidgets
    except ImportError as exc:  # pragma: no cover - problem() names the library first
        raise UserError(f"the window needs PySide6 and its libraries: {exc}") from None
    cfg = sim_config() if args.sim else load_config(args.config)
    if args.wire and cfg.sensor.driver != "sim":
        raise UserError("--wire is for the simulated rig")
    options = RigOptions(wire=args.wire, realtime=True)
    try:
        rig = open_session_rig(cfg, options)
    except DeviceError as exc:
        raise UserError(f"cannot open the rig: {exc}") from None
    said = list(rig.notes)
    if cfg.stage.enable_on_connect:  # the window starts with the motors on, and says so
        try:
            done = rig.enable_motors("[stage] enable_on_connect")
        except DeviceError as exc:
            rig.close()
            raise UserError(f"cannot turn the motors on: {exc}") from None
        if done:
            said.append(done)
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    from sail_rig.gui.main_window import MainWindow, tune_interpreter

    tune_interpreter()

    calibration = None
    if args.cal:
        from sail_rig.gui import analysis

        try:
            calibration = analysis.load_calibration(args.cal)
        except Exception as exc:
            rig.close()
            raise UserError(f"cannot load calibration {args.cal}: {exc}") from None
    window = MainWindow(rig, owns_rig=True, default_dir=args.dir, calibration=calibration, options=options)
    if args.run:
        window.results.open_run(args.run)
        window.tabs.setCurrentWidget(window.results)
    install_sigint(app, window)
    window.show()
    print(f"sail-rig gui: {rig.description}. Esc stops the table, F12 or Ctrl+Shift+A aborts; "
          "Ctrl+Q or Ctrl-C here closes the window.", flush=True)
    for text in said:
        print(f"sail-rig gui: {text}", flush=True)
        window.hub.message("info", text)
    try:
        code = int(app.exec() or 0)
    finally:
        window.shutdown()
    print("sail-rig gui: closed, stage stopped", flush=True)
    return code
