"""Figure conventions shared by the project's plotting tools.

Every figure says what it shows, for which vehicle, when and from what (:func:`title`); every
axis carries its quantity and unit (:func:`label`, one unit per axis); a figure whose numbers
rest on an assumption states it at the bottom (:func:`footnote`).  :func:`attitude_deg` gives
the attitude angles that stay regular at every pitch, so the tail-sitter (hovering at 90 deg
body pitch) plots without Euler-angle jumps.

matplotlib is imported by the callers, not here.
"""
from __future__ import annotations

import datetime as _dt

import numpy as np

__all__ = ["label", "now_text", "title", "footnote", "attitude_deg", "tilt_deg", "strip_unit"]


def label(quantity: str, unit: str) -> str:
    """An axis label: ``"airspeed (m/s)"``."""
    return f"{quantity} ({unit})"


def now_text(t: _dt.datetime | None = None) -> str:
    """A date and time for a title: local time with its zone, ``2025-01-01 12:00 CET``."""
    t = (t or _dt.datetime.now()).astimezone()
    return t.strftime("%Y-%m-%d %H:%M %Z").strip()


def title(fig, what: str, vehicle: str | None = None, when: str | None = None, source: str | None = None,
          fontsize: float = 11.0):
    """The figure's title: ``"<vehicle>: <what>"`` over a smaller line ``"<when> | <source>"``."""
    head = f"{vehicle}: {what}" if vehicle else what
    tail = " | ".join(s for s in (when, source) if s)
    fig.suptitle(head + (f"\n{tail}" if tail else ""), fontsize=fontsize)
    return fig


def footnote(fig, text: str, fontsize: float = 7.5):
    """A caveat or explanation printed under the axes, left-aligned and wrapped; the layout keeps room for it."""
    lines = _wrap(text, max(40, int(fig.get_figwidth() * 72.0 / (0.58 * fontsize)) - 4))   # ~0.58 em a character
    h = (len(lines) * fontsize * 1.35 + 6) / 72.0 / fig.get_figheight()
    engine = fig.get_layout_engine()
    if engine is not None and hasattr(engine, "set") and "rect" in getattr(engine, "get", lambda: {})():
        engine.set(rect=(0.0, h, 1.0, 1.0 - h))
    else:
        fig.subplots_adjust(bottom=max(fig.subplotpars.bottom, h + 0.05))
    fig.text(0.01, 0.004, "\n".join(lines), ha="left", va="bottom", fontsize=fontsize, color="0.25")
    return fig


def _wrap(text: str, width: int) -> list[str]:
    import textwrap
    out = []
    for para in text.split("\n"):
        out += textwrap.wrap(para, width) or [""]
    return out


def strip_unit(name: str) -> str:
    """An input or column name without its unit suffix: ``delta_cmd_elevator_rad`` -> ``delta_cmd_elevator``."""
    for suffix in ("_rad", "_deg", "_V", "_mps", "_m", "_s", "_A", "_W"):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def attitude_deg(quats) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Attitude angles (deg) regular at every pitch, from scalar-first body->NED quaternions (N, 4).

    * elevation: the angle of body x (the tail-sitter's thrust axis, the quadplane's nose) above
      the horizon; 90 for the tail-sitter in hover, the usual pitch for a level aircraft.
    * bank: the angle of body y (the right wing) below the horizon; the usual roll of a level
      aircraft, the sideways tilt of the hovering tail-sitter.
    * heading: the direction the wing's normal faces (body y turned 90 deg left), unwrapped; the
      usual heading of a level aircraft, the direction the hovering tail-sitter's belly faces.

    None of the three jumps when body x passes the vertical (the 3-2-1 Euler angles do: roll and
    yaw swap there); only a knife edge (wing vertical) leaves the heading undefined.
    """
    q = np.asarray(quats, float).reshape(-1, 4)
    n = np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = (q / np.where(n > 0, n, 1.0)).T
    r20 = 2 * (x * z - w * y)                # R[2, 0]: body x's down component
    r21 = 2 * (y * z + w * x)                # R[2, 1]: body y's down component
    r01 = 2 * (x * y - w * z)                # R[0, 1]: body y's north component
    r11 = 1 - 2 * (x * x + z * z)            # R[1, 1]: body y's east component
    elev = np.degrees(np.arcsin(np.clip(-r20, -1.0, 1.0)))
    bank = np.degrees(np.arcsin(np.clip(r21, -1.0, 1.0)))
    head = np.degrees(np.unwrap(np.arctan2(-r01, r11))) if len(q) else np.zeros(0)
    return elev, bank, head


def tilt_deg(quats, up_body) -> np.ndarray:
    """Angle (deg) between a body axis ``up_body`` (the one that points up at rest) and the vertical."""
    q = np.asarray(quats, float).reshape(-1, 4)
    from sitl.physics.rigid_body import quat_to_dcm
    u = np.asarray(up_body, float)
    down = np.array([quat_to_dcm(*qq)[2, :] @ u for qq in q])
    return np.degrees(np.arccos(np.clip(-down, -1.0, 1.0)))
