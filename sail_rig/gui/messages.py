"""The message log: stage commands, device faults, retries and suspensions as they happen,
each with its date and time; filtered by level or text, saved to a file."""

from __future__ import annotations

import html
import time
from dataclasses import dataclass
from pathlib import Path

from PySide6 import QtGui, QtWidgets

COLOURS = {"info": "#333333", "command": "#1f4e9c", "retry": "#a06000", "warning": "#c05000",
           "fault": "#c00000", "suspended": "#7030a0"}
FILTERS = {  # filter name -> levels shown
    "everything": None,
    "faults and warnings": {"fault", "warning", "suspended"},
    "faults": {"fault"},
    "stage commands": {"command"},
    "retries and suspensions": {"retry", "suspended"},
    "information": {"info"},
}
STAMP = "%Y-%m-%d %H:%M:%S"


@dataclass(frozen=True)
class Entry:
    time: float
    level: str
    text: str

    def line(self) -> str:
        ms = int((self.time % 1) * 1000)
        return f"{time.strftime(STAMP, time.localtime(self.time))}.{ms:03d} [{self.level}] {self.text}"


class MessagesPanel(QtWidgets.QWidget):
    def __init__(self, parent=None, max_lines: int = 20000):
        super().__init__(parent)
        self.max_lines = max_lines
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        top = QtWidgets.QHBoxLayout()
        top.addWidget(QtWidgets.QLabel("Show:"))
        self.level_filter = QtWidgets.QComboBox()
        self.level_filter.addItems(list(FILTERS))
        self.level_filter.currentTextChanged.connect(self._refilter)
        top.addWidget(self.level_filter)
        self.search = QtWidgets.QLineEdit()
        self.search.setPlaceholderText("containing… (e.g. point 12, timeout, axis Y)")
        self.search.setClearButtonEnabled(True)
        self.search.textChanged.connect(self._refilter)
        top.addWidget(self.search, 1)
        self.save_button = QtWidgets.QPushButton("Save…")
        self.save_button.setToolTip("write the messages shown (as filtered) to a text file")
        self.save_button.clicked.connect(self._save_dialog)
        top.addWidget(self.save_button)
        clear = QtWidgets.QPushButton("Clear")
        clear.clicked.connect(self.clear)
        top.addWidget(clear)
        lay.addLayout(top)
        self.text = QtWidgets.QPlainTextEdit()
        self.text.setReadOnly(True)
        self.text.setMaximumBlockCount(max_lines)
        self.text.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont))
        lay.addWidget(self.text)
        self.counts_label = QtWidgets.QLabel("")
        lay.addWidget(self.counts_label)
        self.counts: dict[str, int] = {}
        self.entries: list[Entry] = []

    # ------------------------------------------------------------------ compatibility
    @property
    def lines(self) -> list[tuple[str, str]]:
        """(level, text) of every message kept (tests, the status bar)."""
        return [(e.level, e.text) for e in self.entries]

    # ------------------------------------------------------------------ adding
    def _shown(self, e: Entry) -> bool:
        levels = FILTERS.get(self.level_filter.currentText())
        if levels is not None and e.level not in levels:
            return False
        needle = self.search.text().strip().lower()
        return not needle or needle in e.text.lower() or needle in e.level

    def _append(self, e: Entry) -> None:
        col = COLOURS.get(e.level, "#333333")
        self.text.appendHtml(f'<span style="color:{col}">{html.escape(e.line())}</span>')

    def add(self, level: str, text: str, when: float | None = None) -> None:
        e = Entry(when or time.time(), level, text)
        self.entries.append(e)
        if len(self.entries) > self.max_lines:
            del self.entries[: len(self.entries) - self.max_lines]
        self.counts[level] = self.counts.get(level, 0) + 1
        if self._shown(e):
            self._append(e)
        self._show_counts()

    def _show_counts(self) -> None:
        self.counts_label.setText(", ".join(f"{k}: {v}" for k, v in sorted(self.counts.items())))

    def _refilter(self, *_) -> None:
        self.text.clear()
        shown = [e for e in self.entries if self._shown(e)]
        for e in shown[-self.max_lines:]:
            self._append(e)

    def shown_entries(self) -> list[Entry]:
        return [e for e in self.entries if self._shown(e)]

    # ------------------------------------------------------------------ saving
    def save(self, path) -> int:
        """Write the messages shown (as filtered) to ``path``, one a line; returns how many."""
        shown = self.shown_entries()
        Path(path).write_text("".join(e.line() + "\n" for e in shown), encoding="utf-8")
        return len(shown)

    def _save_dialog(self) -> None:
        name = time.strftime("sail-rig-messages-%Y%m%d-%H%M%S.txt")
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Save messages", name, "Text (*.txt);;All files (*)")
        if path:
            try:
                n = self.save(path)
            except OSError as exc:
                self.add("fault", f"cannot save the messages to {path}: {exc.strerror or exc}")
                return
            self.add("info", f"{n} messages saved to {path}")

    def clear(self) -> None:
        self.text.clear()
        self.entries.clear()
        self.counts.clear()
        self.counts_label.setText("")

