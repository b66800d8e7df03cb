"""The message log: device faults, retries and suspensions as they happen."""

from __future__ import annotations

import html
import time

from PySide6 import QtGui, QtWidgets

COLOURS = {"info": "#333333", "retry": "#a06000", "warning": "#c05000", "fault": "#c00000",
           "suspended": "#7030a0"}


class MessagesPanel(QtWidgets.QWidget):
    def __init__(self, parent=None, max_lines: int = 5000):
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        self.text = QtWidgets.QPlainTextEdit()
        self.text.setReadOnly(True)
        self.text.setMaximumBlockCount(max_lines)
        self.text.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont))
        lay.addWidget(self.text)
        row = QtWidgets.QHBoxLayout()
        self.counts_label = QtWidgets.QLabel("")
        row.addWidget(self.counts_label, 1)
        clear = QtWidgets.QPushButton("Clear")
        clear.clicked.connect(self.clear)
        row.addWidget(clear)
        lay.addLayout(row)
        self.counts: dict[str, int] = {}
        self.lines: list[tuple[str, str]] = []  # (level, text), for tests and the status bar

    def add(self, level: str, text: str, when: float | None = None) -> None:
        stamp = time.strftime("%H:%M:%S", time.localtime(when or time.time()))
        col = COLOURS.get(level, "#333333")
        self.text.appendHtml(f'<span style="color:{col}">{stamp} [{html.escape(level)}] {html.escape(text)}</span>')
        self.counts[level] = self.counts.get(level, 0) + 1
        self.lines.append((level, text))
        if len(self.lines) > 10000:
            del self.lines[:5000]
        self.counts_label.setText(", ".join(f"{k}: {v}" for k, v in sorted(self.counts.items())))

    def clear(self) -> None:
        self.text.clear()
        self.counts.clear()
        self.counts_label.setText("")
