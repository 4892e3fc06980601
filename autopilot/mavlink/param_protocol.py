"""The parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET.

The values are the autopilot's ``parameters()`` (the table of :mod:`autopilot.parameters`) plus the
face's read-only SYSID_THISMAV; they are validated and applied by the autopilot's ``set_parameter``.

A PARAM_REQUEST_LIST is answered over several ticks, ``PARAM_VALUES_PER_TICK`` PARAM_VALUEs a tick
(all lists together), to the requester only (as ArduPilot answers on the requesting link).  A
request from a requester whose list is still being sent does not start another list: that list goes
on from where it is until every parameter has been sent once since the latest request, so a storm
of requests gives one list.  A PARAM_REQUEST_READ is answered to the requester too, within the
face's reply budget; the PARAM_VALUE of a PARAM_SET goes to every peer, so every ground station
sees the value now in force.
"""
from __future__ import annotations

from collections import OrderedDict

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot import parameters as _pdefs
from autopilot.mavlink.wire import ACCEPTED


class ParamProtocolMixin:
    """The face's parameter handlers."""

    def _param_values(self) -> dict:
        """name -> value: the autopilot's tunables (``parameters()``) and the face's SYSID_THISMAV."""
        vals = {}
        get = getattr(self.ap, "parameters", None)
        if get is not None:
            try:
                vals = dict(get())
            except Exception:
                self._internal_error("parameters()")
        vals[_pdefs.SYSID_NAME] = self.sysid
        order = [d.name for d in _pdefs.PARAMS if d.name in vals]
        return OrderedDict((n, vals[n]) for n in order + sorted(set(vals) - set(order)))

    def _param_value(self, name: str, vals: dict, alias: str | None = None, to=None):
        names = list(vals)
        d = _pdefs.BY_NAME.get(name)
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if d is not None and d.type == _pdefs.INT32 else \
            mavlink.MAV_PARAM_TYPE_REAL32
        # like ArduPilot, integer parameters travel as their float value (C cast), typed INT32;
        # a parameter asked for by its persona alias is answered under that name
        self._send(self.mav.param_value_encode((alias or name).encode()[:16], float(vals[name]), ptype, len(names),
                                               names.index(name)), to)

    @staticmethod
    def _raw_param_id(m) -> str:
        """``param_id`` as sent (NUL padding removed)."""
        pid = m.param_id
        if isinstance(pid, (bytes, bytearray)):
            pid = pid.split(b"\0", 1)[0].decode("ascii", errors="replace")
        return str(pid).split("\0", 1)[0]

    def _param_id(self, m) -> str:
        """The parameter's own name (a persona alias, e.g. PX4's MIS_TAKEOFF_ALT, translated)."""
        pid = self._raw_param_id(m)
        return self.persona.param_aliases.get(pid, pid)

    def _alias(self, m, name: str):
        """The name the client used, when it is an alias of ``name`` (answers go back under it)."""
        pid = self._raw_param_id(m)
        return pid if pid != name else None

    def _on_param_request_list(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        lists = self._param_lists
        key = self._rx_from                  # None outside a datagram's handling: to every peer
        todo = lists.get(key)
        if todo is not None:                 # being sent: the whole list again from where it is, once
            todo[1] = todo[2]
            self.stats.param_lists_merged += 1
            return
        trusted = self._rx_src is None or self._rx_src[2]
        if len(lists) >= self.PARAM_LISTS_MAX:
            victim = next((k for k, t in lists.items() if not t[3]), None)   # the oldest untrusted one's
            if victim is None and trusted:
                victim = next(iter(lists))
            if victim is None:
                self.stats.tx_replies_shed += 1
                return
            del lists[victim]
        n = len(self._param_values())
        lists[key] = [0, n, n, trusted]

    def _send_param_lists(self):
        """The next PARAM_VALUEs of the lists asked for, at most ``PARAM_VALUES_PER_TICK`` (every tick)."""
        lists = self._param_lists
        if not lists:
            return
        vals = self._param_values()
        names = list(vals)
        budget = self.PARAM_VALUES_PER_TICK
        while lists and budget > 0:
            for key in list(lists):           # the requesters in turn
                if budget <= 0:
                    break
                todo = lists[key]
                self._param_value(names[todo[0] % len(names)], vals, to=key)
                todo[0] += 1
                todo[1] -= 1
                budget -= 1
                if todo[1] <= 0:
                    del lists[key]

    def _on_param_request_read(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        vals = self._param_values()
        names = list(vals)
        if m.param_index >= 0:
            name = names[m.param_index] if m.param_index < len(names) else None
            what = f"index {m.param_index}"
        else:
            name = self._param_id(m)
            what = name
        if name in vals:
            if self._reply_allowed(("PARAM_VALUE", name)):
                self._param_value(name, vals, self._alias(m, name) if m.param_index < 0 else None, self._rx_from)
        else:          # no PARAM_VALUE, as ArduPilot; say why
            self._warn_once_per_s(f"unknown parameter {what}")

    def _on_param_set(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        name = self._param_id(m)
        vals = self._param_values()
        if name not in vals:          # ArduPilot ignores it; we also say why (no PARAM_VALUE)
            self._warn_once_per_s(f"unknown parameter {name}")
            return
        d = _pdefs.BY_NAME.get(name)
        if d is not None and d.readonly:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param write denied ({name}): read-only")
        else:
            code, reason = self._call("set_parameter", name, float(m.param_value))
            if code == ACCEPTED:
                vals = self._param_values()
            else:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param {reason}" if reason else
                                f"Param write denied ({name})")
        self._param_value(name, vals, self._alias(m, name))      # the value now in force (unchanged when refused)
