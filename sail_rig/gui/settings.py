"""The window's layout and plot state, saved on close and restored on the next start (QSettings).

Saved with a layout version: a layout saved by another version of the window is ignored
(panes moved since), and so is one that no longer fits (a window larger than the screen
now, or off every screen, a splitter state that hides a pane).  Preferences (plot views,
estimator, sky-map range, survey settings, run folder) are kept across versions.
"""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

LAYOUT_VERSION = 3  # 3: the Results sky map has a tab of its own
ORGANISATION, APPLICATION = "sail-rig", "gui"


def default_settings() -> QtCore.QSettings:
    """The user's settings (``~/.config/sail-rig/gui.conf`` on Linux; ``$XDG_CONFIG_HOME`` moves it)."""
    return QtCore.QSettings(QtCore.QSettings.Format.IniFormat, QtCore.QSettings.Scope.UserScope,
                            ORGANISATION, APPLICATION)


def _bool(v, default=False) -> bool:
    if v is None:
        return default
    if isinstance(v, str):
        return v.lower() in ("1", "true", "yes")
    return bool(v)


def _fits_a_screen(rect: QtCore.QRect) -> bool:
    """At least half of the window on one screen, and not larger than that screen."""
    for screen in QtGui.QGuiApplication.screens():
        avail = screen.availableGeometry()
        inter = avail.intersected(rect)
        if (rect.width() <= avail.width() + 8 and rect.height() <= avail.height() + 40
                and inter.width() * inter.height() >= 0.5 * rect.width() * rect.height()):
            return True
    return False


def _rect(v) -> QtCore.QRect | None:
    try:
        x, y, w, h = (int(a) for a in v)
    except (TypeError, ValueError):
        return None
    return QtCore.QRect(x, y, w, h) if w > 0 and h > 0 else None


def save_state(window, s: QtCore.QSettings) -> None:
    s.setValue("layout/version", LAYOUT_VERSION)
    s.setValue("layout/geometry", window.saveGeometry())
    g = window.geometry()
    s.setValue("layout/rect", [g.x(), g.y(), g.width(), g.height()])
    for name, sp in window.splitters().items():
        s.setValue(f"layout/{name}", sp.saveState())
    s.setValue("layout/tab", window.tabs.currentIndex())
    s.setValue("layout/results_view", window.results.views.currentIndex())
    s.setValue("plot/live_view", window.live.mode.currentText())
    s.setValue("plot/results_view", window.results.mode.currentText())
    s.setValue("plot/estimator", window.live.method.currentText())
    s.setValue("plot/skymap_auto", window.skymap.auto_range)
    s.setValue("plot/skymap_range_deg", window.skymap.range_deg)
    sp = window.survey_panel
    s.setValue("survey/directory", sp.directory.text())
    s.setValue("survey/pattern", sp.pattern.text())
    for key, f in zip(("n", "rings", "zeta_max_deg", "settle_s"), sp.plan_fields):
        s.setValue(f"survey/{key}", f.text())
    s.setValue("survey/order", sp.order.currentData() or "tour")
    s.setValue("survey/home_first", sp.home_first.isChecked())
    s.setValue("results/follow", window.results.follow.isChecked())
    s.setValue("results/recent", window.results.recent_paths())
    s.setValue("messages/filter", window.messages.level_filter.currentText())
    s.sync()


def restore_state(window, s: QtCore.QSettings) -> list[str]:
    """Apply what ``s`` holds; returns what was ignored and why (for the Messages tab)."""
    notes = []
    version = s.value("layout/version")
    has_layout = s.contains("layout/geometry")
    try:
        version = int(version) if version is not None else None
    except (TypeError, ValueError):
        version = None
    if has_layout and version != LAYOUT_VERSION:
        notes.append(f"saved window layout ignored: it is of layout version {version}, this window's is "
                     f"{LAYOUT_VERSION}")
    elif has_layout:
        geo = s.value("layout/geometry")
        rect = _rect(s.value("layout/rect"))
        if rect is not None and not _fits_a_screen(rect):
            # Qt would squeeze it onto a screen silently; the default layout reads better than that
            notes.append(f"saved window size and place ({rect.width()}x{rect.height()} at {rect.x()},{rect.y()}) "
                         "ignored: they no longer fit the screen")
        elif isinstance(geo, QtCore.QByteArray) and not window.restoreGeometry(geo):
            notes.append("saved window size and place ignored: unreadable")
        for name, sp in window.splitters().items():
            st = s.value(f"layout/{name}")
            if isinstance(st, QtCore.QByteArray):
                before = sp.saveState()
                if not sp.restoreState(st) or (sp.count() and min(sp.sizes()) == 0 and sum(sp.sizes()) > 0):
                    sp.restoreState(before)
                    notes.append(f"saved pane sizes ({name}) ignored: they would hide a pane")
        for key, tabs in (("layout/tab", window.tabs), ("layout/results_view", window.results.views)):
            tab = s.value(key)
            try:
                if tab is not None and 0 <= int(tab) < tabs.count():
                    tabs.setCurrentIndex(int(tab))
            except (TypeError, ValueError):
                pass

    def combo(box: QtWidgets.QComboBox, key: str):
        v = s.value(key)
        if isinstance(v, str) and box.findText(v) >= 0:
            box.setCurrentText(v)
    combo(window.live.mode, "plot/live_view")
    combo(window.results.mode, "plot/results_view")
    combo(window.live.method, "plot/estimator")
    combo(window.messages.level_filter, "messages/filter")
    try:
        rng = float(s.value("plot/skymap_range_deg", 0) or 0)
    except (TypeError, ValueError):
        rng = 0.0
    if s.contains("plot/skymap_auto"):
        window.set_skymap_range(None if _bool(s.value("plot/skymap_auto"), True) or rng <= 0 else rng)
    sp = window.survey_panel
    for key, w in (("survey/directory", sp.directory), ("survey/pattern", sp.pattern)):
        v = s.value(key)
        if isinstance(v, str) and v:
            w.setText(v)
    for key, f in zip(("n", "rings", "zeta_max_deg", "settle_s"), sp.plan_fields):
        v = s.value(f"survey/{key}")
        if isinstance(v, str) and v:
            f.setText(v)
    order = s.value("survey/order")
    if isinstance(order, str) and sp.order.findData(order) >= 0:
        sp.order.setCurrentIndex(sp.order.findData(order))
    sp.home_first.setChecked(_bool(s.value("survey/home_first"), False))
    window.results.follow.setChecked(_bool(s.value("results/follow"), False))
    recent = s.value("results/recent")
    if isinstance(recent, str):
        recent = [recent]
    if isinstance(recent, list):
        for p in reversed(recent[:20]):
            if isinstance(p, str) and QtCore.QFileInfo(p).exists():
                window.results.add_recent(p)
    return notes
