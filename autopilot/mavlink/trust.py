"""Which received packets the face obeys: MAVLink 2 signing and the trusted ground stations.

Two checks sit between the parser and the handlers (the face's ``_datagram`` calls them):

* **Signing** (:mod:`autopilot.mavlink.signing`), once a key is set (``--signing-key-file`` or a
  SETUP_SIGNING): a packet unsigned, badly signed, replayed or too old is refused: counted
  (``FaceStats.rx_unsigned``, ``rx_bad_signature``, ``rx_replayed``), not logged, not handled
  (so a HEARTBEAT among them does not feed the GCS failsafe), and its sender is not learned as a
  peer (it cannot push a ground station out of the peer table).  The spec's exception is kept:
  RADIO_STATUS (and ArduPilot's RADIO) are accepted unsigned, as ArduPilot does, for the telemetry
  radios that insert them; the face has no handler for them and they make no peer.  Unsigned
  HEARTBEATs are refused too (ArduPilot accepts no other unsigned message on a radio link).
* **GCS system ids** (``--gcs-sysid``, like ArduPilot's ``MAV_GCS_SYSID`` with enforcement on):
  from a system id outside the set, commands are answered COMMAND_ACK DENIED, SET_MODE likewise
  (ACK of command 11), mission uploads, items and clears MISSION_ACK DENIED; setpoints,
  PARAM_SET, MISSION_SET_CURRENT, REQUEST_DATA_STREAM and SETUP_SIGNING are ignored; each kind of
  refusal is told by a STATUSTEXT at most every ``REFUSAL_TEXT_GAP_S`` s.  Their HEARTBEATs do not
  feed the GCS failsafe.  Reading (parameter lists and reads, mission downloads) stays open.
  Packets addressed to another system are left to the handlers, which ignore them.

SETUP_SIGNING sets or clears the key as ArduPilot does: only over a trusted link, which here means
any sender while no key is set, or a packet signed with the current key once one is (an unsigned
one never reaches the handler), and only from a trusted GCS system id; refused while armed; an
all-zero key with timestamp 0 turns signing off.  The key lives in memory only: the key file is
read at start, never written, so a restart goes back to it.
"""
from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.mavlink import signing as _sg
from autopilot.mavlink.wire import DENIED

__all__ = ["TrustMixin", "UNSIGNED_ACCEPTED", "parse_gcs_sysids"]

#: message ids accepted without a signature (spec: RADIO_STATUS; ArduPilot: also RADIO)
UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})

#: messages that act on the vehicle: only trusted GCS system ids may send them
_CONTROL = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
                      "SET_POSITION_TARGET_GLOBAL_INT", "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM",
                      "MISSION_ITEM_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "REQUEST_DATA_STREAM",
                      "SETUP_SIGNING", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"})
_MISSION_ACKED = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL"})

_REFUSED = {_sg.UNSIGNED: ("rx_unsigned", "unsigned"), _sg.BAD_SIGNATURE: ("rx_bad_signature", "badly signed"),
            _sg.REPLAYED: ("rx_replayed", "replayed or stale")}


def parse_gcs_sysids(text) -> frozenset | None:
    """``"255,250"`` or ``"250-255"`` (or a mix) -> the set of system ids; None -> None (all).

    Raises ValueError naming what is wrong.
    """
    if text is None:
        return None
    if not isinstance(text, str):
        ids = frozenset(int(v) for v in text)
    else:
        ids = set()
        for part in (p.strip() for p in text.split(",")):
            if not part:
                continue
            lo, sep, hi = part.partition("-")
            try:
                a, b = int(lo), int(hi) if sep else int(lo)
            except ValueError:
                raise ValueError(f"GCS system ids must be numbers or ranges like 250-255, got {part!r}") from None
            if a > b:
                raise ValueError(f"GCS system id range {part!r} runs backwards")
            ids.update(range(a, b + 1))
        ids = frozenset(ids)
    if not ids:
        raise ValueError("no GCS system id given")
    bad = sorted(i for i in ids if not 1 <= i <= 255)
    if bad:
        raise ValueError(f"GCS system ids must be 1..255, got {bad[0]}")
    return ids


class TrustMixin:
    """The face's packet acceptance (signing, GCS system ids) and SETUP_SIGNING."""

    #: at most one STATUSTEXT per kind of refusal this often (wall clock, s)
    REFUSAL_TEXT_GAP_S = 5.0

    def _init_trust(self, signing_key, gcs_sysids):
        self._signer = _sg.Signer(self.mav)
        if signing_key is not None:
            self._signer.set_key(signing_key)
        self.gcs_sysids = parse_gcs_sysids(gcs_sysids)
        self._refusal_texts: dict[str, tuple[float, int]] = {}

    @property
    def signing(self) -> bool:
        """True while a signing key is set."""
        return self._signer.key is not None

    # ------------------------------------------------------------------ signing
    def _authentic(self, m, learn) -> bool:
        """Signing on: is ``m`` accepted?  ``learn()`` makes its sender a peer (signed packets only)."""
        buf = m.get_msgbuf()
        if buf is None or len(buf) < 10:
            self.stats.rx_unsigned += 1
            return False
        verdict = self._signer.check(buf)
        if verdict == _sg.OK:
            if learn is not None:
                learn()
            return True
        if buf[0] == mavlink.PROTOCOL_MARKER_V2:
            sysid, compid, msgid = buf[5], buf[6], buf[7] | buf[8] << 8 | buf[9] << 16
        else:
            sysid, compid, msgid = buf[3], buf[4], buf[5]
        if sysid == self.sysid and compid == self.compid:
            return False          # our own packets looped back: dropped as before, not counted
        if msgid in UNSIGNED_ACCEPTED:
            return True
        counter, what = _REFUSED[verdict]
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self._refusal_text(counter, f"Refused {what} packet(s) from {sysid}/{compid}")
        return False

    def _on_setup_signing(self, m):
        """SETUP_SIGNING: set or clear the key (see the module notes for who may)."""
        if m.target_system != self.sysid or m.target_component not in (0, self.compid):
            self.stats.rx_other_target += 1          # addressed to another system, or broadcast: not for us
            return
        st = self.status
        if st is not None and st.armed:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Signing setup refused: armed")
            return
        key = bytes(int(v) & 0xFF for v in m.secret_key)
        if not any(key):
            if m.initial_timestamp:
                self.statustext(mavlink.MAV_SEVERITY_WARNING,
                                "Signing setup refused: all-zero key (timestamp 0 turns signing off)")
                return
            # told first, still signed: the ground station that asked holds the key until it sees this
            self.statustext(mavlink.MAV_SEVERITY_NOTICE, "Signing off: unsigned packets accepted")
            self._signer.set_key(None)
            return
        self._signer.set_key(key, int(m.initial_timestamp))
        self.statustext(mavlink.MAV_SEVERITY_NOTICE, "Signing on: unsigned packets refused")

    # ------------------------------------------------------------------ GCS system ids
    def _admitted(self, m, mtype) -> bool:
        """Is the handler of ``m`` to run?  False for control (and HEARTBEATs) from an untrusted system id."""
        ids = self.gcs_sysids
        if ids is None:
            return True
        src = m.get_srcSystem()
        if src in ids:
            return True
        if mtype == "HEARTBEAT":
            return False          # not a ground station of ours: its heartbeats keep no failsafe quiet
        if mtype not in _CONTROL:
            return True
        if getattr(m, "target_system", getattr(m, "target", 0)) not in (0, self.sysid) or \
                getattr(m, "target_component", 0) not in (0, self.compid):
            return True           # not for us: the handler ignores it (and counts it)
        self.stats.rx_untrusted += 1
        who = (src, m.get_srcComponent())
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._ack(m.command, DENIED, who)
        elif mtype == "SET_MODE":
            self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, DENIED, who)
        elif mtype in _MISSION_ACKED:
            self.missions._ack(m, mavlink.MAV_MISSION_DENIED, self.missions._type(m))
        self._refusal_text("rx_untrusted", f"Refused {mtype} from system {src}: not a trusted GCS (--gcs-sysid)")
        return False

    # ------------------------------------------------------------------ telling
    def _refusal_text(self, kind: str, text: str):
        """A WARNING STATUSTEXT for a kind of refusal: the first at once, then one every
        REFUSAL_TEXT_GAP_S s at most, saying how many were refused meanwhile (a flood of refused
        packets must not become a flood of text)."""
        now = time.monotonic()
        last, missed = self._refusal_texts.get(kind, (None, 0))
        if last is not None and now - last < self.REFUSAL_TEXT_GAP_S:
            self._refusal_texts[kind] = (last, missed + 1)
            return
        self._refusal_texts[kind] = (now, 0)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{text} (+{missed} more)" if missed else text)
