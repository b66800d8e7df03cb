"""Benchmark: the operator's window while a simulated survey runs with a 10 Hz sensor (issue: GUI).

Runs the window offscreen on the simulated rig in real time (a 40 ms
measurement plus the 60 ms line transfer of a capture: a 10 Hz sensor), starts a ring survey from the window and measures, over
``--seconds`` of the survey, the redraw rate (ticks of the GUI timer, each
reading the latest data and redrawing what changed), how often the live plot
was repainted, and the longest gap between timer ticks (the longest time the
GUI thread was blocked).  Targets: >= 20 redraws/s, longest gap <= 50 ms, with the live
plot showing raw counts (the default; ``--view normalised`` for the other view).

The live phase includes the window planning the next survey (its planned duration): a
400-point tour solved by LKH-3 from a fresh tour cache, in the window's planner process.
``--in-process-plan`` solves it in the window's process instead (the baseline: LKH-3 holds
the interpreter lock while it solves, so the GUI thread cannot tick).  The start phase is
Start to the first move (the pre-flight checks, the plan, the run file).

    python benchmarks/gui.py [--seconds 15] [--n 400] [--view "raw counts"|normalised] [--in-process-plan]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from PySide6 import QtCore, QtWidgets  # noqa: E402


class PaintCounter(QtCore.QObject):
    def __init__(self):
        super().__init__()
        self.n = 0

    def eventFilter(self, obj, ev):
        if ev.type() == QtCore.QEvent.Type.Paint:
            self.n += 1
        return False


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="how long to measure while the survey runs")
    ap.add_argument("--n", type=int, default=400, help="survey points")
    ap.add_argument("--live-seconds", type=float, default=8.0, help="live view measured before the survey")
    ap.add_argument("--warmup", type=float, default=2.0, help="seconds after the start not measured")
    ap.add_argument("--view", choices=("raw counts", "normalised"), default="raw counts",
                    help="the live plot's view during the measurement")
    ap.add_argument("--in-process-plan", action="store_true",
                    help="baseline: plan (solve the tour) in the window's own process, not its planner process")
    args = ap.parse_args(argv)
    cache = tempfile.mkdtemp(prefix="sail-rig-bench-tours-")
    os.environ["SAIL_RIG_CACHE_DIR"] = cache  # a fresh tour cache: the tour is solved, not read back

    from sail_rig.config import sim_config
    from sail_rig.gui.main_window import MainWindow, tune_interpreter

    tune_interpreter()  # as ``sail-rig gui`` does
    from sail_rig.rig import open_rig

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    rig = open_rig(sim_config(), realtime=True, measurement_s=0.04)
    with tempfile.TemporaryDirectory() as tmp:
        settings = QtCore.QSettings(str(Path(tmp) / "gui.ini"), QtCore.QSettings.Format.IniFormat)  # not the user's
        if args.in_process_plan:
            from sail_rig.gui.planner import Planner

            local = Planner()
            local.fallback = "benchmark baseline: planned in the window's process"
            import sail_rig.gui.planner as planner_mod

            planner_mod._shared = local
        w = MainWindow(rig, owns_rig=True, default_dir=tmp, settings=settings)
        w.ask_close = lambda: True
        w.live.mode.setCurrentText(args.view)
        w.survey_panel.n_points.setValue(args.n + 1)  # planned before the measurement; n is typed during it
        w.show()
        counter = PaintCounter()
        w.live.plot.viewport().installEventFilter(counter)
        w.stage_panel.installEventFilter(counter)
        marks = {}

        live = {}

        def live_begin():
            live["t0"], live["n0"] = time.perf_counter(), w.live.updates
            # the operator types N: the window plans that survey (a new tour) for its planned duration
            QtCore.QTimer.singleShot(300, lambda: w.survey_panel.n_points.setText(str(args.n)))

        def start():
            live["t1"], live["n1"] = time.perf_counter(), w.live.updates
            live["stats"] = w.tick_stats(since=live["t0"])
            marks["preview"] = w.survey_panel.plan_label.text()
            pp = w.preview_plan
            marks["solve_s"] = pp.order_info.get("solve_s", float("nan")) if pp is not None else float("nan")
            marks["start"] = time.perf_counter()
            assert w.start_survey(), "the survey did not start"

            def moving():
                r = w.runner
                if r is not None and r.phase == "running" and "moving" not in marks:
                    marks["moving"] = time.perf_counter()
                elif "moving" not in marks:
                    QtCore.QTimer.singleShot(5, moving)
            moving()

        def begin():
            marks["t0"] = time.perf_counter()
            marks["paint0"] = counter.n
            marks["live0"] = w.live.updates
            marks["rec0"] = w._n_done

        def end():
            marks["t1"] = time.perf_counter()
            marks["paint1"] = counter.n
            marks["live1"] = w.live.updates
            marks["rec1"] = w._n_done
            marks["running"] = w.survey_running
            app.quit()

        # Phase 1: live view with no survey (the monitor captures at the sensor's rate).
        t_live = int(1000 * args.live_seconds)
        QtCore.QTimer.singleShot(1000, live_begin)
        QtCore.QTimer.singleShot(1000 + t_live, start)
        # Phase 2: the survey.
        QtCore.QTimer.singleShot(int(1000 + t_live + 1000 * args.warmup), begin)
        QtCore.QTimer.singleShot(int(1000 + t_live + 1000 * (args.warmup + args.seconds)), end)
        app.exec()
        t0, t1 = marks["t0"], marks["t1"]
        st = w.tick_stats(since=t0)
        dt = t1 - t0
        ticks = np.asarray(w.tick_times)
        ts, tm = marks["start"], marks.get("moving", t0)
        during = ticks[(ticks >= ts) & (ticks <= tm)]
        start_gap = float(np.max(np.diff(np.concatenate([[ts], during, [tm]])))) * 1e3
        solved = w.planner.solved_in_child
        how = w.planner.fallback or "in the window's planner process"
        captures = rig.sensor.captures
        w.force_close()
    ls = live["stats"]
    ldt = live["t1"] - live["t0"]
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; GIL switch interval "
          f"{sys.getswitchinterval() * 1e3:.1f} ms; timer interval {w.timer.interval()} ms; live view: {args.view}")
    print(f"GUI benchmark, phase 1: {ldt:.1f} s of live view (no survey; sensor measurement 0.04 s + 0.06 s line: 10 Hz)")
    print(f"  live image updates:             {(live['n1'] - live['n0']) / ldt:.1f} /s")
    print(f"  redraws (timer ticks):          {ls['ticks']} = {ls['rate_hz']:.1f} /s")
    print(f"  longest gap between ticks:      {ls['max_gap_ms']:.1f} ms; 99th percentile {ls['p99_gap_ms']:.1f} ms")
    print(f"  meanwhile the next survey was planned ({how}; plans solved in the child: {solved}):")
    print(f"    {marks['preview']}; LKH-3 solve {marks['solve_s']:.2f} s")
    print(f"GUI benchmark, start: Start to the first move (pre-flight checks, plan, run file) "
          f"{(tm - ts):.2f} s; longest gap between ticks {start_gap:.1f} ms")
    redraw = st["rate_hz"]
    gap = st["max_gap_ms"]
    print(f"GUI benchmark, phase 2: {dt:.1f} s of a {args.n}-point simulated survey (real time, same sensor)")
    print(f"  survey still running at the end: {marks['running']}; points recorded while measured: "
          f"{marks['rec1'] - marks['rec0']}; sensor captures in all: {captures}")
    print(f"  redraws (timer ticks):          {st['ticks']} = {redraw:.1f} /s   (target >= 20 /s)")
    print(f"  paints of plot + stage panel:   {(marks['paint1'] - marks['paint0']) / dt:.1f} /s")
    print(f"  live image updates:             {(marks['live1'] - marks['live0']) / dt:.1f} /s")
    print(f"  longest gap between ticks:      {gap:.1f} ms   (target <= 50 ms); 99th percentile "
          f"{st['p99_gap_ms']:.1f} ms")
    print(f"  work per tick: mean {st['mean_work_ms']:.2f} ms, max {st['max_work_ms']:.2f} ms")
    ok = (redraw >= 20 and gap <= 50 and marks["running"] and ls["rate_hz"] >= 20
          and ls["max_gap_ms"] <= 50)
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
