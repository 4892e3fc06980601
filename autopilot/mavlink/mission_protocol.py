"""The MAVLink mission protocol of the autopilot's face (upload, download, clear, set current).

Part of the MAVLink edge (pymavlink lives here and in :mod:`autopilot.mavlink.face`).
It keeps the MAVLink items as uploaded (for download), translates them into the
core's :class:`autopilot.mission.MissionItem` (local NED from home) and hands the
whole mission to the autopilot (``set_mission``) only when every item has arrived
and been understood: a refused upload changes nothing.

Protocol, as in https://mavlink.io/en/services/mission.html:

* upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) answered by MISSION_ITEM_INT
  (or the legacy MISSION_ITEM) -> MISSION_ACK.  A request with no answer is sent again
  after ``RETRY_S`` of wall time; after ``TIMEOUT_S`` without progress the upload is
  abandoned (MISSION_ACK OPERATION_CANCELLED).  A second MISSION_COUNT from the uploader restarts
  it.  Each list (MISSION, FENCE, RALLY) has an upload of its own, as ArduPilot has one protocol
  handler per type: a rally upload started before a fence upload has ended does not cancel it.  The upload belongs to its uploader (system and component id), as ArduPilot's: while it is
  in progress a MISSION_COUNT, MISSION_ITEM(_INT) or MISSION_CLEAR_ALL from anyone else is
  answered MISSION_ACK MAV_MISSION_DENIED and changes nothing.
* download: MISSION_REQUEST_LIST -> MISSION_COUNT (MISSION_ACK DENIED while an upload is in
  progress, as ArduPilot); MISSION_REQUEST_INT(seq) ->
  MISSION_ITEM_INT; MISSION_REQUEST(seq) -> MISSION_ITEM.
* MISSION_CLEAR_ALL -> MISSION_ACK; MISSION_SET_CURRENT and MAV_CMD_DO_SET_MISSION_CURRENT
  -> MISSION_CURRENT; progress: MISSION_CURRENT (1 Hz and on change) and MISSION_ITEM_REACHED.
* a MISSION_ITEM(_INT) with current=2 (3: altitude only) outside an upload is ArduPilot's
  guided goto, flown in GUIDED and answered by MISSION_ACK.
* three item lists, by ``mission_type``: MISSION, FENCE and RALLY, each uploaded, downloaded and
  cleared on its own (MISSION_CLEAR_ALL with MAV_MISSION_TYPE_ALL clears all three); the
  requests, items and acks of an upload carry its type.  An autopilot without ``set_fence``
  refuses FENCE and RALLY uploads (MAV_MISSION_UNSUPPORTED).

FENCE items (frames GLOBAL*, as MISSION items; see :mod:`autopilot.fence`):
NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION (param1 the polygon's vertex count, the same in
each of its consecutive vertices, at least 3), NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION (param1
the radius, m, > 0) and NAV_FENCE_RETURN_POINT (at most one: the guided breach action's target).  RALLY items:
NAV_RALLY_POINT (its altitude in the frame).  A malformed fence (a polygon of fewer than three
vertices, counts that disagree, a radius <= 0) is refused with MAV_MISSION_INVALID_PARAM1 and a
STATUSTEXT naming the item; the fence or rally points loaded before stay.

Sequence 0: with ``home_item`` (the ArduPilot persona) item 0 is the home position,
as ArduPilot and MAVProxy's waypoint files have it: an uploaded item 0 is not flown
and a download returns the current home there.  Without it (PX4 persona) every item
is flown.

Items understood (frames GLOBAL, GLOBAL_RELATIVE_ALT, GLOBAL_TERRAIN_ALT (the ground
is flat at home altitude) and their _INT forms; MISSION for items without a position):
NAV_WAYPOINT (p1 hold s, p2 acceptance radius m), NAV_LOITER_UNLIM, NAV_LOITER_TIME
(p1 s), NAV_RETURN_TO_LAUNCH, NAV_LAND / NAV_VTOL_LAND (latitude and longitude 0:
where the vehicle is), NAV_TAKEOFF / NAV_VTOL_TAKEOFF (altitude in the frame),
NAV_DELAY (p1 s), DO_VTOL_TRANSITION (p1 3 MC / 4 FW), DO_CHANGE_SPEED (p2 m/s; -1
no change).  Any other command is refused at upload (MAV_MISSION_UNSUPPORTED,
with a STATUSTEXT naming the item) rather than skipped in flight.  An item whose target
lies lower than the autopilot's TGT_MIN_ALT above home (landing excepted) refuses the
upload with MAV_MISSION_INVALID_PARAM7 (its z) and a STATUSTEXT naming the item and the
altitudes; the mission loaded before stays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.api import Mode
from autopilot.fence import Circle, Fence, Polygon, RallyPoint
from autopilot.mission import MissionItem

__all__ = ["MissionProtocol", "RawItem", "translate_item", "translate_fence", "translate_rally", "fence_items",
           "rally_items"]

M = mavlink
_GLOBAL_AMSL = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
_GLOBAL_REL = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
_GLOBAL = _GLOBAL_AMSL + _GLOBAL_REL
_NO_POSITION_FRAMES = _GLOBAL + (M.MAV_FRAME_MISSION,)

MAX_ITEMS = 700

_MISSION, _FENCE, _RALLY = M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY
_TYPES = (_MISSION, _FENCE, _RALLY)
_TYPE_NAME = {_MISSION: "Mission", _FENCE: "Fence", _RALLY: "Rally"}
_VERTEX = {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
_CIRCLE = {M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}


@dataclass(frozen=True)
class RawItem:
    """A MAVLink mission item as uploaded (x, y in degrees for global frames)."""
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple          #: param1..param4
    x: float
    y: float
    z: float

    @classmethod
    def from_message(cls, m) -> "RawItem":
        is_int = m.get_type() == "MISSION_ITEM_INT"
        x, y = m.x, m.y
        if is_int and m.frame in _GLOBAL:
            x, y = m.x * 1e-7, m.y * 1e-7
        return cls(int(m.seq), int(m.frame), int(m.command), int(m.current), int(m.autocontinue),
                   (m.param1, m.param2, m.param3, m.param4), float(x), float(y), float(m.z))


class _Refused(Exception):
    def __init__(self, code: int, text: str):
        super().__init__(text)
        self.code = code


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _north_east(raw: RawItem, geo, home) -> tuple:
    """(north, east) m from home of a global-frame item; raises ``_Refused``."""
    if raw.frame not in _GLOBAL:
        raise _Refused(M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {raw.frame} not supported (use a global frame)")
    lat, lon = raw.x, raw.y
    if not (_finite(lat) and -90.0 <= lat <= 90.0):
        raise _Refused(M.MAV_MISSION_INVALID_PARAM5_X, "latitude out of range")
    if not (_finite(lon) and -180.0 <= lon <= 180.0):
        raise _Refused(M.MAV_MISSION_INVALID_PARAM6_Y, "longitude out of range")
    n, e, _ = geo.to_ned(lat, lon, home[2])
    if max(abs(n), abs(e)) > 1e5:
        raise _Refused(M.MAV_MISSION_INVALID_PARAM5_X, "more than 100 km from home")
    return float(n), float(e)


def translate_item(raw: RawItem, geo, home) -> MissionItem:
    """The core's item for ``raw``; raises ``_Refused(code, why)``."""
    cmd, fr, p = raw.command, raw.frame, raw.params

    def position(optional: bool):
        if optional and fr == M.MAV_FRAME_MISSION:
            return None, None
        if optional and fr in _GLOBAL and raw.x == 0.0 and raw.y == 0.0:
            return None, None
        return _north_east(raw, geo, home)

    def down():
        z = raw.z
        if not _finite(z):
            raise _Refused(M.MAV_MISSION_INVALID_PARAM7, "altitude must be finite")
        if fr in _GLOBAL_AMSL:
            return float(home[2] - z)
        if fr in _GLOBAL_REL:
            return -float(z)
        return None

    def seconds(v, what):
        if not (_finite(v) and 0.0 <= v <= 86400.0):
            raise _Refused(M.MAV_MISSION_INVALID_PARAM1, f"{what} must be 0..86400 s")
        return float(v)

    seq = raw.seq
    if cmd == M.MAV_CMD_NAV_WAYPOINT:
        n, e = position(False)
        radius = p[1] if _finite(p[1]) and p[1] > 0 else 0.0
        return MissionItem(seq, "waypoint", n, e, down(), hold_s=seconds(p[0] if _finite(p[0]) else 0.0, "hold time"),
                           radius_m=float(radius))
    if cmd in (M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME):
        n, e = position(True)
        d = down() if fr in _GLOBAL and raw.z != 0.0 else None
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return MissionItem(seq, "loiter_unlim", n, e, d)
        return MissionItem(seq, "loiter_time", n, e, d, hold_s=seconds(p[0], "loiter time"))
    if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return MissionItem(seq, "rtl")
    if cmd in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_VTOL_LAND):
        if fr not in _NO_POSITION_FRAMES:
            raise _Refused(M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {fr} not supported")
        n, e = position(True)
        return MissionItem(seq, "land", n, e)
    if cmd in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_VTOL_TAKEOFF):
        if fr not in _GLOBAL:
            raise _Refused(M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {fr} not supported")
        if not _finite(raw.z):
            raise _Refused(M.MAV_MISSION_INVALID_PARAM7, "altitude must be finite")
        alt = raw.z - home[2] if fr in _GLOBAL_AMSL else raw.z
        if not 1.0 <= alt <= 500.0:
            raise _Refused(M.MAV_MISSION_INVALID_PARAM7, f"take-off altitude {alt:.1f} m outside 1..500 m")
        return MissionItem(seq, "takeoff", altitude_m=float(alt))
    if cmd == M.MAV_CMD_NAV_DELAY:
        if not (_finite(p[0]) and p[0] >= 0.0):
            raise _Refused(M.MAV_MISSION_INVALID_PARAM1, "only a delay in seconds (param1 >= 0) is supported")
        return MissionItem(seq, "delay", hold_s=seconds(p[0], "delay"))
    if cmd == M.MAV_CMD_DO_VTOL_TRANSITION:
        if p[0] not in (float(M.MAV_VTOL_STATE_MC), float(M.MAV_VTOL_STATE_FW)):
            raise _Refused(M.MAV_MISSION_INVALID_PARAM1, "transition state must be 3 (MC) or 4 (FW)")
        return MissionItem(seq, "transition", value=float(p[0]))
    if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
        speed = p[1]
        if not _finite(speed) or speed == -1.0:
            return _no_change(seq)
        if speed <= 0.0:
            raise _Refused(M.MAV_MISSION_INVALID_PARAM2, "speed must be > 0 m/s (or -1: no change)")
        return MissionItem(seq, "change_speed", value=float(speed))
    raise _Refused(M.MAV_MISSION_UNSUPPORTED, f"{_cmd_name(cmd)} not supported")


def _cmd_name(cmd: int) -> str:
    e = M.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else str(cmd)


def translate_fence(raw_items, geo, home) -> Fence:
    """The core's :class:`autopilot.fence.Fence` (zones, return point) of uploaded FENCE items;
    raises ``_Refused(code, "item N: why")``."""
    zones, ret = [], None
    k, n_items = 0, len(raw_items)
    while k < n_items:
        r = raw_items[k]
        cmd, p1 = r.command, r.params[0]
        try:
            if cmd in _VERTEX:
                if not (_finite(p1) and p1 == int(p1) and p1 >= 3):
                    raise _Refused(M.MAV_MISSION_INVALID_PARAM1,
                                   f"polygon vertex count {p1:g}: a polygon needs at least 3 vertices")
                count = int(p1)
                if k + count > n_items:
                    raise _Refused(M.MAV_MISSION_INVALID_PARAM1,
                                   f"polygon of {count} vertices, but only {n_items - k} items left")
                vertices = []
                for j in range(k, k + count):
                    r = raw_items[j]
                    if r.command != cmd or r.params[0] != p1:
                        raise _Refused(M.MAV_MISSION_INVALID_PARAM1,
                                       f"vertex {j - k + 1} of a {count}-vertex polygon is {_cmd_name(r.command)} "
                                       f"with param1 {r.params[0]:g}")
                    vertices.append(_north_east(r, geo, home))
                zones.append(Polygon(tuple(vertices), inclusion=_VERTEX[cmd]))
                k += count
                continue
            if cmd in _CIRCLE:
                if not (_finite(p1) and 0.0 < p1 <= 1e5):
                    raise _Refused(M.MAV_MISSION_INVALID_PARAM1, f"circle radius {p1:g} m: must be > 0")
                n, e = _north_east(r, geo, home)
                zones.append(Circle(n, e, float(p1), inclusion=_CIRCLE[cmd]))
            elif cmd == M.MAV_CMD_NAV_FENCE_RETURN_POINT:
                if ret is not None:
                    raise _Refused(M.MAV_MISSION_INVALID, "a second return point")
                ret = _north_east(r, geo, home)
            else:
                raise _Refused(M.MAV_MISSION_UNSUPPORTED, f"{_cmd_name(cmd)} is no fence item")
        except _Refused as exc:
            raise _Refused(exc.code, f"item {r.seq}: {exc}") from None
        k += 1
    return Fence(tuple(zones), ret)


def translate_rally(raw_items, geo, home) -> list:
    """The core's :class:`autopilot.fence.RallyPoint` list of uploaded RALLY items; raises ``_Refused``."""
    out = []
    for r in raw_items:
        try:
            if r.command != M.MAV_CMD_NAV_RALLY_POINT:
                raise _Refused(M.MAV_MISSION_UNSUPPORTED, f"{_cmd_name(r.command)} is no rally point")
            n, e = _north_east(r, geo, home)
            if not _finite(r.z):
                raise _Refused(M.MAV_MISSION_INVALID_PARAM7, "altitude must be finite")
            alt = r.z - home[2] if r.frame in _GLOBAL_AMSL else r.z
        except _Refused as exc:
            raise _Refused(exc.code, f"item {r.seq}: {exc}") from None
        out.append(RallyPoint(n, e, float(alt)))
    return out


def fence_items(fence: Fence, geo, home) -> list[RawItem]:
    """FENCE items (MISSION_ITEM_INT's fields, global frame with altitude relative to home) of the
    core's :class:`autopilot.fence.Fence`: each polygon's vertices, each circle, the return point
    (altitude 0).  What a download of a fence set on the core directly returns."""
    out = []

    def add(cmd, p1, n, e):
        lat, lon, _ = geo.to_geodetic(n, e, 0.0)
        out.append(RawItem(len(out), M.MAV_FRAME_GLOBAL_RELATIVE_ALT, cmd, 0, 1, (float(p1), 0.0, 0.0, 0.0),
                           float(lat), float(lon), 0.0))
    for z in fence.zones:
        if isinstance(z, Polygon):
            cmd = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if z.inclusion else \
                M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
            for n, e in z.vertices:
                add(cmd, len(z.vertices), n, e)
        else:
            cmd = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if z.inclusion else M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
            add(cmd, z.radius, z.north, z.east)
    if fence.return_point is not None:
        add(M.MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, *fence.return_point)
    return out


def rally_items(points, geo, home) -> list[RawItem]:
    """RALLY items of the core's rally points (altitude relative to home; 0 where a point has none)."""
    out = []
    for k, r in enumerate(points):
        lat, lon, _ = geo.to_geodetic(r.north, r.east, 0.0)
        out.append(RawItem(k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_RALLY_POINT, 0, 1, (0.0,) * 4,
                           float(lat), float(lon), float(r.altitude_m or 0.0)))
    return out


def _no_change(seq: int) -> MissionItem:
    """DO_CHANGE_SPEED with speed -1: a no-op item (kept so the sequence numbers stay)."""
    return MissionItem(seq, "delay", hold_s=0.0)


class MissionProtocol:
    """Mission transfer and progress for a :class:`autopilot.mavlink.face.MavlinkFace`."""

    RETRY_S = 0.5
    TIMEOUT_S = 8.0

    def __init__(self, face, home_item: bool):
        self.face = face
        self.home_item = bool(home_item)
        self.raw: list[RawItem] = []          # the mission as uploaded (download returns it)
        self.stored: dict = {_FENCE: [], _RALLY: []}   # the fence and rally items as uploaded
        #: the core's fence / rally objects those items became (a fence set on the core directly, not
        #: by an upload, is downloaded from the core's own zones instead: :func:`fence_items`)
        self._installed: dict = {_FENCE: None, _RALLY: None}
        #: uploads in progress, by mission type: each list has its own (as ArduPilot's one protocol
        #: handler per type), so a rally upload started before a fence upload ends does not cancel it
        self._ups: dict = {}
        self._last_key = None

    # ------------------------------------------------------------------ helpers
    def _ack(self, m, code: int, mission_type: int = M.MAV_MISSION_TYPE_MISSION):
        f = self.face
        f._send(f.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(), code, mission_type))

    @staticmethod
    def _type(m) -> int:
        return int(getattr(m, "mission_type", 0) or 0)

    def _someone_elses_upload(self, m) -> bool:
        """An upload of ``m``'s list (all of them for MAV_MISSION_TYPE_ALL) is in progress and ``m`` is
        not from its uploader: refuse ``m`` (DENIED)."""
        mt = self._type(m)
        src = (m.get_srcSystem(), m.get_srcComponent())
        ups = self._ups.values() if mt == M.MAV_MISSION_TYPE_ALL else [u for u in (self._ups.get(mt),) if u]
        if all(up["src"] == src for up in ups):
            return False
        self._ack(m, M.MAV_MISSION_DENIED, self._type(m))
        return True

    # ------------------------------------------------------------------ upload
    def on_count(self, m):
        f = self.face
        mt = self._type(m)
        if self._someone_elses_upload(m):
            return
        if mt not in _TYPES or (mt != _MISSION and not hasattr(f.ap, "set_fence")):
            if m.count:
                f._warn_once_per_s("only missions are supported (no fence or rally points)")
            self._ack(m, M.MAV_MISSION_ACCEPTED if m.count == 0 else M.MAV_MISSION_UNSUPPORTED, mt)
            return
        if m.count > MAX_ITEMS:
            f._warn_once_per_s(f"{_TYPE_NAME[mt].lower()} too long ({m.count} > {MAX_ITEMS} items)")
            self._ack(m, M.MAV_MISSION_NO_SPACE, mt)
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        if m.count == 0:
            self._ups.pop(mt, None)
            self._install([], m, mt)
            return
        self._ups[mt] = dict(src=src, type=mt, count=int(m.count), items=[], next=0, t_req=0.0,
                             t_progress=self.face._now())
        self._request(self._ups[mt])

    def _request(self, up):
        f = self.face
        f._send(f.mav.mission_request_int_encode(up["src"][0], up["src"][1], up["next"], up["type"]))
        up["t_req"] = self.face._now()

    def on_item(self, m):
        mt = self._type(m)
        if mt not in _TYPES:
            return
        up = self._ups.get(mt)
        if mt == _MISSION and m.current in (2, 3) and up is None:
            self._guided_item(m)
            return
        if up is None or (m.get_srcSystem(), m.get_srcComponent()) != up["src"]:
            # not uploading, or someone else's: say so (MAVLink: MISSION_ACK with an error)
            self._ack(m, M.MAV_MISSION_DENIED if up is not None else M.MAV_MISSION_ERROR, mt)
            return
        if m.seq != up["next"]:
            if m.seq < up["next"]:
                return            # a duplicate of an item we have: ignore, our request is on its way
            self._request(up)     # out of order: ask again for the one we need
            return
        up["items"].append(RawItem.from_message(m))
        up["next"] += 1
        up["t_progress"] = self.face._now()
        if up["next"] < up["count"]:
            self._request(up)
            return
        items = up["items"]
        del self._ups[mt]
        self._install(items, m, mt)

    def _guided_item(self, m):
        """ArduPilot's guided goto: a MISSION_ITEM(_INT) with current=2 (go there) or 3 (change altitude
        only), in GUIDED, answered by MISSION_ACK (MAVProxy's ``guided`` without reposition)."""
        f = self.face
        r = RawItem.from_message(m)
        st = f.status
        if st is None or st.mode != Mode.GUIDED:
            f._warn_once_per_s("guided waypoint ignored: not in GUIDED")
            self._ack(m, M.MAV_MISSION_DENIED)
            return
        try:
            if r.frame not in _GLOBAL:
                raise _Refused(M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {r.frame} not supported")
            if not _finite(r.z):
                raise _Refused(M.MAV_MISSION_INVALID_PARAM7, "altitude must be finite")
            down = float(f.home[2] - r.z) if r.frame in _GLOBAL_AMSL else -float(r.z)
            n, e, _ = f._current_target()
            if m.current == 2:
                item = translate_item(RawItem(r.seq, r.frame, M.MAV_CMD_NAV_WAYPOINT, 0, 1, (0.0,) * 4, r.x, r.y, r.z),
                                      f.geo, f.home)
                n, e = item.north_m, item.east_m
        except _Refused as exc:
            f.statustext(M.MAV_SEVERITY_WARNING, f"Guided waypoint refused: {exc}")
            self._ack(m, exc.code)
            return
        code, reason = f._call("goto", n, e, down, None)
        if code != M.MAV_RESULT_ACCEPTED:
            f.statustext(M.MAV_SEVERITY_WARNING, f"Guided waypoint refused: {reason}")
        # a refused value (a target below TGT_MIN_ALT): INVALID; the state does not allow it: ERROR
        self._ack(m, M.MAV_MISSION_ACCEPTED if code == M.MAV_RESULT_ACCEPTED else
                  M.MAV_MISSION_INVALID if code == M.MAV_RESULT_DENIED else M.MAV_MISSION_ERROR)

    def _install(self, raw_items, m, mt: int = _MISSION):
        """Translate and hand over a complete upload (all or nothing)."""
        if mt != _MISSION:
            self._install_fence_or_rally(raw_items, m, mt)
            return
        f = self.face
        core = []
        try:
            for r in raw_items:
                if self.home_item and r.seq == 0:
                    continue
                core.append(translate_item(r, f.geo, f.home))
        except _Refused as exc:           # the reason first, so a client has it when the ACK arrives
            f.statustext(M.MAV_SEVERITY_WARNING, f"Mission refused: item {r.seq}: {exc}")
            self._ack(m, exc.code)
            return
        # a target below the autopilot's lowest target altitude (TGT_MIN_ALT; landing excepted): its
        # z / param7 is invalid.  The core's own check (set_mission) would refuse it too, less precisely
        allowed = getattr(f.ap, "target_allowed", None)
        if callable(allowed):
            st = f.status
            home_down = float(st.home_ned_m[2]) if st is not None else 0.0
            for it in core:
                down = it.target_down_m(home_down)
                res = allowed(down, f"item {it.seq}") if down is not None else None
                if res is not None and not res.accepted:
                    f.statustext(M.MAV_SEVERITY_WARNING, f"Mission refused: {res.reason}")
                    self._ack(m, M.MAV_MISSION_INVALID_PARAM7)
                    return
        code, reason = f._call("set_mission", core)
        if code != M.MAV_RESULT_ACCEPTED:
            f.statustext(M.MAV_SEVERITY_WARNING, f"Mission refused: {reason}")
            self._ack(m, M.MAV_MISSION_INVALID if code == M.MAV_RESULT_DENIED else M.MAV_MISSION_ERROR)
            return
        self.raw = list(raw_items)
        self._ack(m, M.MAV_MISSION_ACCEPTED)
        n = len(core)
        f.statustext(M.MAV_SEVERITY_INFO, f"Mission: {n} item{'s' if n != 1 else ''} received")
        self._fresh_current()

    def _install_fence_or_rally(self, raw_items, m, mt: int):
        f = self.face
        name = _TYPE_NAME[mt]
        try:
            if mt == _FENCE:
                what = translate_fence(raw_items, f.geo, f.home)
                zones = what.zones
                n_poly = sum(isinstance(z, Polygon) for z in zones)
                said = f"{n_poly} polygon{'s' if n_poly != 1 else ''}, {len(zones) - n_poly} circle" \
                       f"{'s' if len(zones) - n_poly != 1 else ''}"
                code, reason = f._call("set_fence", what)
            else:
                what = translate_rally(raw_items, f.geo, f.home)
                said = f"{len(what)} point{'s' if len(what) != 1 else ''}"
                code, reason = f._call("set_rally", what)
        except _Refused as exc:           # the reason first, so a client has it when the ACK arrives
            f.statustext(M.MAV_SEVERITY_WARNING, f"{name} refused: {exc}")
            self._ack(m, exc.code, mt)
            return
        if code != M.MAV_RESULT_ACCEPTED:
            f.statustext(M.MAV_SEVERITY_WARNING, f"{name} refused: {reason}")
            self._ack(m, M.MAV_MISSION_INVALID if code == M.MAV_RESULT_DENIED else M.MAV_MISSION_ERROR, mt)
            return
        self.stored[mt] = list(raw_items)
        self._installed[mt] = self._core_list(mt)
        self._ack(m, M.MAV_MISSION_ACCEPTED, mt)
        f.statustext(M.MAV_SEVERITY_INFO, f"{name}: {said} received")

    def poll(self):
        """Re-request a lost item; abandon a stalled upload (called every controller step)."""
        if not self._ups:
            return
        for up in list(self._ups.values()):
            self._poll_upload(up)

    def _poll_upload(self, up):
        now = self.face._now()
        if now - up["t_progress"] > self.TIMEOUT_S:
            del self._ups[up["type"]]
            f = self.face
            f._send(f.mav.mission_ack_encode(up["src"][0], up["src"][1], M.MAV_MISSION_OPERATION_CANCELLED,
                                             up["type"]))
            name = _TYPE_NAME[up["type"]]
            f.statustext(M.MAV_SEVERITY_WARNING, f"{name} upload timed out: {name.lower()} unchanged")
        elif now - up["t_req"] > self.RETRY_S:
            self._request(up)

    # ------------------------------------------------------------------ download
    def _core_list(self, mt: int):
        """The core's fence (FENCE) or rally points (RALLY) object, or None (an autopilot without them)."""
        return getattr(self.face.ap, "fence" if mt == _FENCE else "rally", None)

    def _download_items(self, mt: int = _MISSION) -> list[RawItem]:
        if mt != _MISSION:
            core = self._core_list(mt)
            if core is not None and core is not self._installed.get(mt):
                # set on the core directly (or cleared there): its own zones, as items
                f = self.face
                self.stored[mt] = fence_items(core, f.geo, f.home) if mt == _FENCE else rally_items(core, f.geo, f.home)
                self._installed[mt] = core
            return list(self.stored.get(mt, ()))
        items = list(self.raw)
        if self.home_item:
            lat, lon, alt = self.face.home
            home = RawItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, (0.0, 0.0, 0.0, 0.0),
                           lat, lon, alt)
            items = [home] + [r for r in items if r.seq != 0]
        return items

    # download answers go to the requester, within the face's reply budget (a repeat in one datagram once)
    def on_request_list(self, m):
        f = self.face
        mt = self._type(m)
        if not f._reply_allowed(("MISSION_COUNT", mt)):
            return
        if mt in self._ups:
            # someone is uploading this list: no download until it is done (ArduPilot denies it the same way)
            self._ack(m, M.MAV_MISSION_DENIED, mt)
            return
        n = len(self._download_items(mt)) if mt in _TYPES else 0
        f._send(f.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), n, mt), f._rx_from)

    def on_request(self, m):
        f = self.face
        if not f._reply_allowed(("MISSION_ITEM", self._type(m), m.seq, m.get_type())):
            return
        mt = self._type(m)
        if mt not in _TYPES:
            self._ack(m, M.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        items = self._download_items(mt)
        if not 0 <= m.seq < len(items):
            self._ack(m, M.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        r = items[m.seq]
        cur = 1 if mt == _MISSION and r.seq == self._current_seq() else 0
        dst = (m.get_srcSystem(), m.get_srcComponent())
        if m.get_type() == "MISSION_REQUEST_INT":
            x, y = r.x, r.y
            if r.frame in _GLOBAL:
                x, y = int(round(r.x * 1e7)), int(round(r.y * 1e7))
            else:
                x, y = int(round(x)), int(round(y))
            f._send(f.mav.mission_item_int_encode(dst[0], dst[1], r.seq, r.frame, r.command, cur, r.autocontinue,
                                                  *[float(v) for v in r.params], x, y, r.z, mt), f._rx_from)
        else:
            f._send(f.mav.mission_item_encode(dst[0], dst[1], r.seq, r.frame, r.command, cur, r.autocontinue,
                                              *[float(v) for v in r.params], r.x, r.y, r.z, mt), f._rx_from)

    # ------------------------------------------------------------------ clear, current, progress
    def on_clear_all(self, m):
        mt = self._type(m)
        if self._someone_elses_upload(m):
            return
        everything = mt == M.MAV_MISSION_TYPE_ALL
        if mt == _MISSION or everything:
            self.face._call("clear_mission")
            self.raw = []
        for kind, method in ((_FENCE, "clear_fence"), (_RALLY, "clear_rally")):
            if (mt == kind or everything) and hasattr(self.face.ap, method):
                self.face._call(method)
                self.stored[kind] = []
                self._installed[kind] = self._core_list(kind)
        for kind in list(self._ups):
            if everything or kind == mt:
                del self._ups[kind]
        self._ack(m, M.MAV_MISSION_ACCEPTED, mt)
        self._fresh_current()

    def set_current(self, seq) -> tuple[int, str]:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT -> (MAV_RESULT, reason)."""
        if not _finite(seq) or float(seq) != int(seq) or seq < 0:
            return M.MAV_RESULT_DENIED, "sequence number must be a whole number >= 0"
        seq = int(seq)
        if self.home_item and seq == 0:
            seq = 1                      # like ArduPilot: item 0 is home, the mission starts at 1
        res = self.face._call("set_mission_current", seq)
        self._fresh_current()
        return res

    def _fresh_current(self):
        """MISSION_CURRENT from a status read now (the answer to a change, even if nothing changed)."""
        self.face._refresh_status()
        self.send_current()

    def on_set_current(self, m):
        code, reason = self.set_current(m.seq)
        if code != M.MAV_RESULT_ACCEPTED:
            self.face._warn_once_per_s(f"set current: {reason}")

    def _current_seq(self) -> int:
        st = self.face.status
        return -1 if st is None else int(st.mission_seq)

    def send_current(self):
        msg = self.current_message()
        if msg is not None:
            self.face._send(msg)

    def current_message(self):
        """MISSION_CURRENT (with MAVLink 2's total, mission_state and mission_mode) or None."""
        f = self.face
        st = f.status
        if st is None:
            return None
        total = st.mission_count + (1 if self.home_item and st.mission_count else 0)
        if st.mission_count == 0:
            state, seq = M.MISSION_STATE_NO_MISSION, 0
        elif st.mission_complete:
            state, seq = M.MISSION_STATE_COMPLETE, max(0, st.mission_seq)
        elif st.mode == f.auto_mode:
            state, seq = M.MISSION_STATE_ACTIVE, st.mission_seq
        else:
            state, seq = M.MISSION_STATE_NOT_STARTED if st.mission_seq <= (1 if self.home_item else 0) \
                else M.MISSION_STATE_PAUSED, st.mission_seq
        seq = max(0, min(65535, int(seq)))
        return f.mav.mission_current_encode(seq, min(total, 65535), state, 1 if st.mode == f.auto_mode else 0)

    def on_status(self, st):
        """For every status read: MISSION_ITEM_REACHED for each item done, MISSION_CURRENT on change."""
        f = self.face
        for seq in st.mission_reached:
            f._send(f.mav.mission_item_reached_encode(max(0, min(65535, int(seq)))))
        key = (max(0, min(65535, int(st.mission_seq))), st.mission_count, st.mission_complete, st.mode == f.auto_mode)
        if key != self._last_key:
            self._last_key = key
            self.send_current()
