"""Window layout and plot state saved on close and restored, with a version; a layout that no
longer fits is ignored.  Every test uses a settings file of its own (never the user's)."""

from __future__ import annotations

import os

import pytest

pytest.importorskip("PySide6")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore  # noqa: E402

from gui_fixtures import make_window, temp_settings  # noqa: E402,F401
from sail_rig.gui import settings as st  # noqa: E402


def test_layout_and_plot_state_come_back(make_window, tmp_path):
    ini = tmp_path / "gui.ini"
    w = make_window(settings=temp_settings(ini))
    w.resize(1300, 820)
    w.main_split.setSizes([760, 520])
    sizes = w.main_split.sizes()
    w.live.mode.setCurrentText("raw counts")
    w.results.mode.setCurrentText("raw counts")
    w.live.method.setCurrentText("centroid")
    w.set_skymap_range(0.3)
    w.survey_panel.pattern.setText("{unit}-{n}-{date}.h5")
    w.survey_panel.n_points.setValue(123)
    w.messages.level_filter.setCurrentText("faults")
    w.results.follow.setChecked(True)
    w.tabs.setCurrentWidget(w.runs)
    w.close()
    assert w._closed and ini.exists()
    w2 = make_window(settings=temp_settings(ini), n=None, rings=None, settle=None)
    assert w2.size() == QtCore.QSize(1300, 820)
    assert abs(w2.main_split.sizes()[1] - sizes[1]) <= 2
    assert w2.live.mode.currentText() == "raw counts" and w2.live.plot.mode == "raw counts"
    assert w2.results.mode.currentText() == "raw counts"
    assert w2.live.method.currentText() == "centroid" and w2.estimator.method == "centroid"
    assert w2.skymap.range_deg == 0.3 and not w2.skymap.auto_range and not w2.skymap_auto.isChecked()
    assert w2.survey_panel.pattern.text() == "{unit}-{n}-{date}.h5"
    assert w2.survey_panel.n_points.value() == 123
    assert w2.messages.level_filter.currentText() == "faults"
    assert w2.results.follow.isChecked()
    assert w2.tabs.currentWidget() is w2.runs
    assert w2.survey_panel.directory.text() == str(tmp_path)  # --dir given: it wins over the saved one


def test_a_layout_of_another_version_is_ignored(make_window, tmp_path):
    ini = tmp_path / "gui.ini"
    s = temp_settings(ini)
    s.setValue("layout/version", st.LAYOUT_VERSION - 1)
    s.setValue("layout/geometry", QtCore.QByteArray(b"garbage"))
    s.setValue("plot/live_view", "raw counts")  # a preference: kept across versions
    s.sync()
    w = make_window(settings=temp_settings(ini))
    assert any("layout ignored" in t and f"version {st.LAYOUT_VERSION - 1}" in t for _, t in w.messages.lines) or \
        any("layout ignored" in m.text for m in w.hub.messages)
    assert w.live.mode.currentText() == "raw counts"


def test_a_layout_that_no_longer_fits_the_screen_is_ignored(make_window, tmp_path):
    ini = tmp_path / "gui.ini"
    w = make_window(settings=temp_settings(ini))
    w.setGeometry(30000, 30000, 1300, 800)  # saved on a screen that is not there any more
    w.results.splitters["results_upper"].setSizes([0, 900])  # and a pane hidden
    st.save_state(w, temp_settings(ini))
    w.force_close()
    w2 = make_window(settings=temp_settings(ini))
    texts = [m.text for m in w2.hub.messages] + [t for _, t in w2.messages.lines]
    assert any("no longer fit the screen" in t and "at 30000,30000" in t for t in texts)
    assert any("would hide a pane" in t for t in texts)
    assert w2.geometry().x() < 10000 and w2.size() == QtCore.QSize(1400, 880)
    assert min(w2.results.splitters["results_upper"].sizes()) > 0


def test_defaults_use_the_users_settings_location_which_tests_redirect(tmp_path_factory):
    s = st.default_settings()
    assert os.environ["XDG_CONFIG_HOME"] in s.fileName()  # the session fixture moved it
