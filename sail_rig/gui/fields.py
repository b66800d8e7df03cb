"""Number entry that never changes what the operator typed.

A ``QDoubleSpinBox`` with a range drops keystrokes that would leave it: typing
250 into a box limited to 180 deg leaves 25, and a move goes to 25 without a
word.  ``NumberField`` keeps the text as typed, marks it red while it is not a
number or is out of range (the tooltip says why), and ``check()`` gives the
value or the sentence to show; the action that uses it refuses, never clamps.
"""

from __future__ import annotations

import math

from PySide6 import QtCore, QtWidgets

INVALID_STYLE = "QLineEdit { border: 2px solid #c00000; background: #fff0f0; }"


def parse_number(text: str, integer: bool = False) -> float | int | None:
    """The number in ``text`` (a decimal comma is accepted), or None."""
    t = text.strip().replace("\u2212", "-")  # a typographic minus
    for unit in ("deg", "°", "s"):
        if t.endswith(unit):
            t = t[: -len(unit)].strip()
            break
    if t.count(",") == 1 and "." not in t:
        t = t.replace(",", ".")
    try:
        v = float(t)
    except ValueError:
        return None
    if not math.isfinite(v):
        return None
    if integer:
        if v != int(v):
            return None
        return int(v)
    return v


class NumberField(QtWidgets.QLineEdit):
    """A number between ``lo`` and ``hi`` (inclusive), typed freely and checked."""

    value_changed = QtCore.Signal(float)  # a new valid value (editing finished)

    def __init__(self, lo: float, hi: float, value: float = 0.0, *, decimals: int = 3, integer: bool = False,
                 unit: str = "", name: str = "value", parent=None):
        super().__init__(parent)
        self.lo, self.hi = lo, hi
        self.decimals = 0 if integer else decimals
        self.integer = integer
        self.unit = unit
        self.name = name
        self._last_valid = value
        self.setAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
        self.setValue(value)
        self.textChanged.connect(self._mark)
        self.editingFinished.connect(self._finished)

    # ------------------------------------------------------------------ API
    def setRange(self, lo: float, hi: float) -> None:
        self.lo, self.hi = lo, hi
        self._mark()

    def setValue(self, v: float) -> None:
        self.setText(self.format(v))
        self._last_valid = v
        self._mark()

    def format(self, v: float) -> str:
        if self.integer:
            return str(int(v))
        return f"{v:.{self.decimals}f}"

    def range_text(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        return f"[{self.lo:g}, {self.hi:g}]{u}"

    def check(self) -> tuple[float | None, str]:
        """(value, "") when the text is a number in range, else (None, what is wrong)."""
        text = self.text()
        v = parse_number(text, self.integer)
        u = f" {self.unit}" if self.unit else ""
        if v is None:
            kind = "a whole number" if self.integer else "a number"
            return None, f"{self.name}: '{text.strip()}' is not {kind}"
        if not self.lo <= v <= self.hi:
            return None, f"{self.name}: {v:g}{u} is outside the allowed range {self.range_text()}"
        return v, ""

    def value(self) -> float:
        """The value typed if valid, else the last valid one (use ``check()`` before acting)."""
        v, _ = self.check()
        return self._last_valid if v is None else v

    @property
    def valid(self) -> bool:
        return self.check()[0] is not None

    # ------------------------------------------------------------------ internals
    def _mark(self) -> None:
        v, msg = self.check()
        self.setStyleSheet("" if v is not None else INVALID_STYLE)
        self.setToolTip(msg or f"{self.name}, {self.range_text()}")

    def _finished(self) -> None:
        v, _ = self.check()
        if v is not None and v != self._last_valid:
            self._last_valid = v
            self.value_changed.emit(float(v))
