"""The Runs tab: every run file of the run folder (and the runs made in this window), finished or
interrupted, with Resume for an interrupted one and Open in Results for any."""

from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from .runs import RunEntry, scan_runs

COLUMNS = ("run file", "state", "points", "created", "plan", "note")
STATE_COLOURS = {"finished": "#2a7a2a", "interrupted": "#b06000", "empty": "#b06000", "running": "#1f4e9c",
                 "being written": "#1f4e9c",
                 "unreadable": "#c00000", "not a survey": "#777777"}


class RunsPanel(QtWidgets.QWidget):
    resume_requested = QtCore.Signal(str)
    open_requested = QtCore.Signal(str)
    note_requested = QtCore.Signal(str)  # edit the note of this run file

    def __init__(self, parent=None):
        super().__init__(parent)
        self.directory = Path(".")
        self.extra: list[str] = []  # runs made in this window, wherever they are
        self.active: str | None = None  # the run a survey of this window is writing
        self.entries: list[RunEntry] = []
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        top = QtWidgets.QHBoxLayout()
        self.folder_label = QtWidgets.QLabel("")
        top.addWidget(self.folder_label, 1)
        self.refresh_button = QtWidgets.QPushButton("Refresh")
        self.refresh_button.clicked.connect(self.refresh)
        top.addWidget(self.refresh_button)
        lay.addLayout(top)
        self.table = QtWidgets.QTableWidget(0, len(COLUMNS))
        self.table.setHorizontalHeaderLabels(list(COLUMNS))
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.SingleSelection)
        hh = self.table.horizontalHeader()
        hh.setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.ResizeToContents)
        hh.setStretchLastSection(True)
        self.table.itemSelectionChanged.connect(self._selection)
        self.table.cellDoubleClicked.connect(lambda r, c: self._note() if COLUMNS[c] == "note" else self._open())
        lay.addWidget(self.table, 1)
        buttons = QtWidgets.QHBoxLayout()
        self.resume_button = QtWidgets.QPushButton("Resume")
        self.resume_button.setToolTip("continue the selected interrupted run at its first point not yet recorded")
        self.resume_button.clicked.connect(self._resume)
        self.open_button = QtWidgets.QPushButton("Open in Results")
        self.open_button.clicked.connect(self._open)
        self.note_button = QtWidgets.QPushButton("Edit note…")
        self.note_button.setToolTip("change the operator's note stored in the selected run file (also after the "
                                    "survey; the note it replaces is kept in the file's note_history)")
        self.note_button.clicked.connect(self._note)
        buttons.addWidget(self.resume_button)
        buttons.addWidget(self.open_button)
        buttons.addWidget(self.note_button)
        buttons.addStretch(1)
        lay.addLayout(buttons)
        self.detail = QtWidgets.QLabel("")
        self.detail.setWordWrap(True)
        self.detail.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        lay.addWidget(self.detail)
        self._selection()

    def set_directory(self, directory) -> None:
        self.directory = Path(directory)
        self.refresh()

    def add_run(self, path) -> None:
        p = str(path)
        if p not in self.extra:
            self.extra.append(p)

    def refresh(self) -> None:
        keep = self.selected()
        self.entries = scan_runs(self.directory, self.extra)
        self.folder_label.setText(f"runs in {self.directory.resolve()} and those made in this window: "
                                  f"{len(self.entries)}")
        t = self.table
        t.setRowCount(len(self.entries))
        for r, e in enumerate(self.entries):
            state = e.state
            if self.active and Path(self.active).resolve() == e.path.resolve():
                state = "running"
            elif e.writer:
                state = "being written"
            elif e.not_closed and e.state != "finished":
                state = f"{e.state} (not closed)"
            cells = [e.name, state, e.points_text(), e.created, e.plan_name, e.note]
            for c, text in enumerate(cells):
                item = QtWidgets.QTableWidgetItem(text)
                if c == 1:
                    key = state if state in ("running", "being written") else e.state
                    item.setForeground(QtGui.QColor(STATE_COLOURS.get(key, "#333333")))
                if c == 0:
                    item.setToolTip(str(e.path))
                t.setItem(r, c, item)
        if keep is not None:
            for r, e in enumerate(self.entries):
                if e.path == keep.path:
                    t.selectRow(r)
                    break
        self._selection()

    def selected(self) -> RunEntry | None:
        rows = {i.row() for i in self.table.selectedIndexes()}
        if len(rows) != 1:
            return None
        r = rows.pop()
        return self.entries[r] if 0 <= r < len(self.entries) else None

    def select(self, path) -> bool:
        for r, e in enumerate(self.entries):
            if e.path.resolve() == Path(path).resolve():
                self.table.selectRow(r)
                return True
        return False

    def _selection(self) -> None:
        e = self.selected()
        active = e is not None and self.active is not None and Path(self.active).resolve() == e.path.resolve()
        self.resume_button.setEnabled(e is not None and e.resumable and not active)
        self.open_button.setEnabled(e is not None and e.state not in ("unreadable", "not a survey"))
        self.note_button.setEnabled(e is not None and e.state not in ("unreadable", "not a survey"))
        if e is None:
            self.detail.setText("select a run: Resume continues an interrupted one, Open shows it in Results")
        elif e.writer and not active:
            self.detail.setText(f"{e.name}: being written by {e.writer}; Resume is possible once it has ended")
        elif e.problem:
            self.detail.setText(f"{e.name}: {e.problem}")
        elif e.state == "finished":
            self.detail.setText(f"{e.name}: all {e.n_total} points recorded")
        else:
            self.detail.setText(f"{e.name}: {e.n_recorded} of {e.n_total} points recorded; Resume continues "
                                f"at the first point not yet recorded" + (" (the window is writing it)" if active
                                                                          else ""))

    def _resume(self) -> None:
        e = self.selected()
        if e is not None:
            self.resume_requested.emit(str(e.path))

    def _note(self) -> None:
        e = self.selected()
        if e is not None:
            self.note_requested.emit(str(e.path))

    def _open(self) -> None:
        e = self.selected()
        if e is not None:
            self.open_requested.emit(str(e.path))
