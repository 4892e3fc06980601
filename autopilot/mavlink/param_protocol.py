"""The parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET.

The values are the autopilot's ``parameters()`` (the table of :mod:`autopilot.parameters`) plus the
face's read-only SYSID_THISMAV, then the persona's own names (PX4's aliases and views of ours,
:mod:`autopilot.mavlink.persona`); they are validated and applied by the autopilot's
``set_parameter`` (a view's changes together, ``set_parameters``). A persona's defaults (PX4's
failsafe and geofence values) are set on the autopilot when the face starts. A ``--params`` file is
translated line by line as PARAM_SETs of its names would be (:meth:`ParamProtocolMixin.param_file_changes`).

Encoding, by persona (``Persona.param_bytewise``; AUTOPILOT_VERSION says which):

* ArduPilot (C cast, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``): an INT32 parameter's value
  travels as its float value; a PARAM_SET's ``param_type`` is not used, as ArduPilot.
* PX4 (bytewise, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``): the INT32 bit pattern sits in
  the float field; a PARAM_SET must name the parameter's own type (INT32 or REAL32), else it is
  refused without a PARAM_VALUE, as PX4 refuses it (``param types mismatch param: NAME``).

A value that is not a whole number for an INT32 parameter is refused (a STATUSTEXT and the current
value), like an out-of-range one; a bytewise value sent C-cast to the ArduPilot persona (2 as
2.8e-45) is such a value, and is not rounded to 0.

A PARAM_REQUEST_LIST is answered over several ticks, ``PARAM_VALUES_PER_TICK`` PARAM_VALUEs a tick
(all lists together), to the requester only (as ArduPilot answers on the requesting link).  A
request from a requester whose list is still being sent does not start another list: that list goes
on from where it is until every parameter has been sent once since the latest request, so a storm
of requests gives one list.  A PARAM_REQUEST_READ is answered to the requester too, within the
face's reply budget; the PARAM_VALUE of a PARAM_SET goes to every peer, so every ground station
sees the value now in force.
"""
from __future__ import annotations

import struct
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
        out = OrderedDict((n, vals[n]) for n in order + sorted(set(vals) - set(order)))
        # then the persona's own names (PX4's), in the order of its tables, those whose parameters we have
        for alias, ours in self.persona.param_aliases.items():
            if ours in vals:
                out[alias] = vals[ours]
        for name, view in self.persona.param_views.items():
            try:
                out[name] = view.read(vals)
            except KeyError:                  # an autopilot without the parameters behind it
                pass
        return out

    def _apply_persona_defaults(self):
        """Set the persona's own defaults (PX4's failsafe and geofence values) on the autopilot, all
        together, when the face starts (an autopilot without ``set_parameters`` keeps its own)."""
        setter = getattr(self.ap, "set_parameters", None)
        if not self.persona.param_defaults or setter is None:
            return
        vals, changes = dict(self._param_values()), {}
        for name, value in self.persona.param_defaults:
            if self.persona.param_aliases.get(name, name) not in vals:
                continue                      # (an autopilot without the parameters behind it)
            step = self.persona.param_changes(name, value, vals)
            changes.update(step)
            vals.update(step)
        if changes:
            res = setter(changes)
            if not getattr(res, "accepted", True):
                raise ValueError(f"the {self.persona.name} persona's defaults refused: {getattr(res, 'reason', res)}")

    def param_file_changes(self, entries, source) -> tuple[dict, dict, str]:
        """A parameter file's lines (:func:`autopilot.parameters.read_entries`) for this persona:
        ``(changes, sim, warning)``, the changes to our parameters (name -> value, to be applied
        together), the SIM_* values, and one summary of the lines skipped ("" if none).

        Each line is taken in file order, as a ground station sending the file one PARAM_SET a line
        would: ours, and the persona's own names (PX4's aliases and views) translated by
        :meth:`Persona.param_changes`, the PARAM_SET path's translation, on top of the lines before
        it. A value equal to the one in force (REAL32 at float32 precision, as it travels over
        MAVLink; a view that already reads it) changes nothing, so that a file saved from the
        emulator loads back unchanged. Skipped: read-only SYSID_THISMAV; a QGroundControl line of
        another component; a name in one of the persona's autopilot's parameter groups that is not
        ours (a parameter of a real vehicle we do not model). Refused (ValueError ``source:line:
        why``): a name of the other persona's, a name of the other autopilot's groups, an unknown
        name, a fraction for an integer, a value out of range or one a view cannot take.
        """
        from autopilot.mavlink.persona import PERSONAS, param_group, persona as make_persona
        pers = self.persona
        vals = dict(self._param_values())
        others = [make_persona(n) for n in PERSONAS if n != pers.name]
        changes, sim, unmodelled, components = {}, {}, [], {}
        for e in entries:
            where, name = f"{source}:{e.line}", e.name
            if e.component is not None and e.component != self.compid:
                components[e.component] = components.get(e.component, 0) + 1
                continue
            if name in _pdefs.SIM_BY_NAME:
                try:
                    _pdefs.check_value(name, e.value)
                except _pdefs.ParamRefused as exc:
                    raise ValueError(f"{where}: {exc}") from None
                sim[name] = e.value
                continue
            d = _pdefs.definition(name)
            if d is not None and d.readonly:
                continue
            if name in vals:
                step = self._file_line_changes(name, e.value, vals, where)
                changes.update(step)
                vals.update(step)
                continue
            other = next((p for p in others if name in p.param_names()), None)
            if other is not None:
                behind = _behind(other, name, vals)
                raise ValueError(f"{where}: {name} is {other.family}'s name (the {other.name} persona's, "
                                 f"--persona {other.name}); the {pers.name} persona takes ours"
                                 + (f": {behind}" if behind else ""))
            group = param_group(name)
            if group in pers.param_groups:
                unmodelled.append(name)
                continue
            fam = next((p for p in others if group in p.param_groups), None)
            if fam is not None:
                raise ValueError(f"{where}: {name} is not {_a(pers.family)} parameter but {fam.family}'s (its group "
                                 f"{group}_); the {pers.name} persona takes ours and {pers.family}'s names "
                                 f"({_a(fam.family)} file loads with --persona {fam.name})")
            raise ValueError(f"{where}: unknown parameter {name}: expected one of ours or {_a(pers.family)} "
                             f"parameter (the {pers.name} persona's list: docs/parameters.md)")
        return changes, sim, _skipped_summary(source, pers.family, unmodelled, components)

    def _file_line_changes(self, name: str, value: float, vals: dict, where: str) -> dict:
        """The changes one file line makes (``name`` listed: ours or the persona's); ValueError ``where: why``."""
        view = self.persona.param_views.get(name)
        if view is not None:
            try:
                now = view.read(vals)
            except KeyError:
                now = None
            if now is not None and _same_value(now, value, view.is_int):
                return {}                     # it reads that already: nothing to change
        else:
            ours = self.persona.param_aliases.get(name, name)
            d = _pdefs.definition(ours)
            is_int = d is not None and d.type == _pdefs.INT32
            if _same_value(vals[ours], value, is_int):
                return {}
            why = _pdefs.whole_number_refusal(name, value) if is_int else ""
            if why:
                raise ValueError(f"{where}: {why} (an INT32 parameter)")
        try:
            step = self.persona.param_changes(name, value, vals)
            for k, v in step.items():
                _pdefs.check_value(k, v)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}" if name in str(exc) else f"{where}: {name}: {exc}") from None
        return step

    def _answer(self, listed: str, vals: dict, to=None):
        """PARAM_VALUE of a parameter by the name it is listed under (ours, a persona alias or view)."""
        view = self.persona.param_views.get(listed)
        if view is not None:
            self._view_value(view, vals, to)
            return
        ours = self.persona.param_aliases.get(listed, listed)
        self._param_value(ours, vals, listed if listed != ours else None, to)

    def _param_value(self, name: str, vals: dict, alias: str | None = None, to=None):
        names = list(vals)
        value, ptype = self._param_encode(name, vals[name])
        # a parameter asked for by its persona alias is answered under that name (and its index)
        shown = alias if alias in vals else name
        self._send(self.mav.param_value_encode((alias or name).encode()[:16], value, ptype, len(names),
                                               names.index(shown)), to)

    def _param_encode(self, name: str, value) -> tuple[float, int]:
        """``(param_value, param_type)`` of a PARAM_VALUE: INT32 parameters bytewise (PX4) or as their
        float value (ArduPilot's C cast), typed INT32; the others REAL32."""
        d = _pdefs.definition(name)
        if d is None or d.type != _pdefs.INT32:
            return float(value), mavlink.MAV_PARAM_TYPE_REAL32
        if self.persona.param_bytewise:
            return _int32_as_float(int(value)), mavlink.MAV_PARAM_TYPE_INT32
        return float(int(value)), mavlink.MAV_PARAM_TYPE_INT32

    def _param_decode(self, name: str, m) -> tuple[float | None, str, bool]:
        """The value a PARAM_SET asks for -> ``(value or None, why not, answer with PARAM_VALUE)``."""
        d = _pdefs.definition(name)
        is_int = d is not None and d.type == _pdefs.INT32
        raw = float(m.param_value)
        if self.persona.param_bytewise:
            want = mavlink.MAV_PARAM_TYPE_INT32 if is_int else mavlink.MAV_PARAM_TYPE_REAL32
            if m.param_type != want:          # PX4 refuses it and sends no PARAM_VALUE
                return None, f"param types mismatch param: {name}", False
            if is_int:
                return float(_float_as_int32(raw)), "", True
            return raw, "", True
        why = _pdefs.whole_number_refusal(name, raw) if is_int else ""
        if why:
            return None, f"Param {why}", True
        return raw, "", True

    def _param_error(self, m, name: str, index: int, error: int):
        """PARAM_ERROR to the sender, where the persona's autopilot sends one (ArduPilot)."""
        if self.persona.param_error:
            self._send(self.mav.param_error_encode(m.get_srcSystem(), m.get_srcComponent(), name.encode()[:16],
                                                   index, error))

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
            if key is None or todo[4] != self._rx_seq:     # (once for all the repeats in one datagram)
                todo[1] = todo[2]
                todo[4] = self._rx_seq
            self.stats.param_lists_merged += 1
            return
        if key is not None and self._param_lists_done.get(key) == self._rx_seq:
            # the rest of a datagram whose list has been sent already (a storm the input budget
            # spread over more ticks than the list took): its repeats are answered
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
        lists[key] = [0, n, n, trusted, self._rx_seq]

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
                self._answer(names[todo[0] % len(names)], vals, to=key)
                todo[0] += 1
                todo[1] -= 1
                budget -= 1
                if todo[1] <= 0:
                    del lists[key]
                    if key is not None:
                        done = self._param_lists_done
                        done[key] = todo[4]
                        done.move_to_end(key)
                        while len(done) > self.PARAM_LISTS_MAX:
                            done.popitem(last=False)

    # ------------------------------------------------------------------ a persona's views (PX4's GF_*, NAV_RCL_ACT ...)
    def _view_value(self, view, vals: dict, to=None):
        """PARAM_VALUE of a persona view, with its index in the list (65535, "not from a list", if it
        is not listed)."""
        try:
            value = view.read(vals)
        except Exception:
            self._internal_error(f"parameter view {view.name}")
            return
        if view.is_int:
            enc = _int32_as_float(int(value)) if self.persona.param_bytewise else float(int(value))
            ptype = mavlink.MAV_PARAM_TYPE_INT32
        else:
            enc, ptype = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        index = list(vals).index(view.name) if view.name in vals else 65535
        self._send(self.mav.param_value_encode(view.name.encode()[:16], enc, ptype, len(vals), index), to)

    def _view_set(self, view, m):
        """PARAM_SET of a persona view: its value decoded with its own type, turned into changes of
        ours and applied together; the PARAM_VALUE of the view in force answers it."""
        raw = float(m.param_value)
        if self.persona.param_bytewise:
            want = mavlink.MAV_PARAM_TYPE_INT32 if view.is_int else mavlink.MAV_PARAM_TYPE_REAL32
            if m.param_type != want:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"param types mismatch param: {view.name}")
                return
            value = float(_float_as_int32(raw)) if view.is_int else raw
        else:
            value = raw
        why = ""
        try:
            changes = self.persona.param_changes(view.name, value, self._param_values())
        except ValueError as exc:
            why = str(exc)
        else:
            code, reason = (ACCEPTED, "") if not changes else self._call("set_parameters", changes)
            if code != ACCEPTED:
                why = reason or f"{view.name} refused"
        if why:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param {why}")
            self._param_error(m, view.name, -1, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
        self._view_value(view, self._param_values())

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
            view = self.persona.param_views.get(name)
            if view is not None:
                if self._reply_allowed(("PARAM_VALUE", name)):
                    self._view_value(view, vals, self._rx_from)
                return
        if m.param_index >= 0 and name in vals:           # by index: under the name it is listed as
            if self._reply_allowed(("PARAM_VALUE", name)):
                self._answer(name, vals, self._rx_from)
        elif name in vals:
            if self._reply_allowed(("PARAM_VALUE", name)):
                self._param_value(name, vals, self._alias(m, name), self._rx_from)
        else:          # no PARAM_VALUE, as ArduPilot (which sends PARAM_ERROR); say why
            self._warn_once_per_s(f"unknown parameter {what}")
            self._param_error(m, self._raw_param_id(m) if m.param_index < 0 else "", max(-1, min(m.param_index, 32767)),
                              mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)

    def _on_param_set(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        name = self._param_id(m)
        view = self.persona.param_views.get(name)
        if view is not None:
            self._view_set(view, m)
            return
        vals = self._param_values()
        if name not in vals:          # no PARAM_VALUE (ArduPilot: PARAM_ERROR); we also say why
            self._warn_once_per_s(f"unknown parameter {name}")
            self._param_error(m, self._raw_param_id(m), -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        d = _pdefs.definition(name)
        if d is not None and d.readonly:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param write denied ({name}): read-only")
            self._param_error(m, self._raw_param_id(m), -1, mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED)
        else:
            value, why, answer = self._param_decode(name, m)
            if value is None:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, why)
                if not answer:
                    return
                self._param_error(m, self._raw_param_id(m), -1, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            else:
                code, reason = self._call("set_parameter", name, value)
                if code == ACCEPTED:
                    vals = self._param_values()
                else:
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param {reason}" if reason else
                                    f"Param write denied ({name})")
                    self._param_error(m, self._raw_param_id(m), -1, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
        self._param_value(name, vals, self._alias(m, name))      # the value now in force (unchanged when refused)


def _same_value(now, value: float, is_int: bool) -> bool:
    """``value`` (from a file) is the one in force: INT32 equal, REAL32 equal as float32s."""
    try:
        if is_int:
            return float(int(now)) == value
        return struct.pack("<f", float(now)) == struct.pack("<f", value)
    except (OverflowError, ValueError, TypeError, struct.error):
        return False


def _a(word: str) -> str:
    """``word`` with its indefinite article."""
    return ("an " if word[:1].upper() in "AEIOU" else "a ") + word


def _behind(other, name: str, vals: dict) -> str:
    """Our parameters behind the other persona's ``name`` (for the error saying what to set instead)."""
    if name in other.param_aliases:
        return other.param_aliases[name]
    view = other.param_views[name]
    try:
        return ", ".join(view.write(view.read(vals), vals)) or ""
    except (KeyError, ValueError):
        return ""


def _skipped_summary(source, family: str, unmodelled: list, components: dict) -> str:
    """The one warning of a parameter file's skipped lines ("" if none)."""
    parts = []
    if unmodelled:
        first = ", ".join(unmodelled[:5]) + (f" and {len(unmodelled) - 5} more" if len(unmodelled) > 5 else "")
        parts.append(f"{len(unmodelled)} {family} parameter{'s' if len(unmodelled) != 1 else ''} the emulator "
                     f"does not model ({first})")
    if components:
        n = sum(components.values())
        ids = ", ".join(str(c) for c in sorted(components))
        parts.append(f"{n} parameter{'s' if n != 1 else ''} of other components (component {ids})")
    return f"{source}: skipped " + " and ".join(parts) if parts else ""


def _int32_as_float(v: int) -> float:
    """The float whose bits are the INT32 ``v`` (MAVLink's bytewise parameter encoding)."""
    return struct.unpack("<f", struct.pack("<i", v))[0]


def _float_as_int32(f: float) -> int:
    """The INT32 whose bits are the float32 ``f``."""
    return struct.unpack("<i", struct.pack("<f", f))[0]
