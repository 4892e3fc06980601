"""Checks of matplotlib Figures before they are saved: titles, axis labels with units, footnotes (no pixels)."""
from __future__ import annotations

import re

import numpy as np

UNIT = re.compile(r"\([^()]+\)\s*$|\[[^\[\]]+\]\s*$")


def axes_without_units(fig) -> list[str]:
    """The axes of ``fig`` whose y label (and, where set, x label) does not end in a unit in brackets."""
    bad = []
    for k, ax in enumerate(fig.axes):
        name = ax.get_title() or f"axes {k}"
        if not UNIT.search(ax.get_ylabel()):
            bad.append(f"{name}: ylabel {ax.get_ylabel()!r}")
        if ax.get_xlabel() and not UNIT.search(ax.get_xlabel()):
            bad.append(f"{name}: xlabel {ax.get_xlabel()!r}")
    return bad


def suptitle(fig) -> str:
    return fig._suptitle.get_text() if fig._suptitle is not None else ""


def figure_texts(fig) -> str:
    """Every free text of the figure (footnotes), joined."""
    return "\n".join(t.get_text() for t in fig.texts)


def line(ax, label_start: str):
    """The (x, y) data of the line of ``ax`` whose legend label starts with ``label_start``."""
    for ln in ax.get_lines():
        if ln.get_label().startswith(label_start):
            return np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
    raise AssertionError(f"no line {label_start!r} in {[ln.get_label() for ln in ax.get_lines()]}")


def axis_titled(fig, start: str):
    for ax in fig.axes:
        if ax.get_title().startswith(start):
            return ax
    raise AssertionError(f"no axes titled {start!r} in {[ax.get_title() for ax in fig.axes]}")
