"""``python -m sitl --estimator on`` over loopback UDP with the real autopilot: arming refused until the
filter has converged (``PreArm: ...``), EKF_STATUS_REPORT streamed, and the attitude and position
telemetry the estimate's (close to the truth in ``truth.csv``, not equal to it)."""
from __future__ import annotations

import json
import math
import time

import numpy as np

from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import Client, free_udp_port, mavlink, start_sitl, stop_sitl, wait_started

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _angle_deg(q1, q2) -> float:
    """The angle of the rotation between two attitudes, from the vector part of ``q1* q2`` (well
    conditioned at small angles, where an arc cosine of their dot product is not)."""
    w1, v1 = q1[0], np.asarray(q1[1:])
    w2, v2 = q2[0], np.asarray(q2[1:])
    w = w1 * w2 + float(np.dot(v1, v2))
    v = w1 * v2 - w2 * v1 - np.cross(v1, v2)
    return math.degrees(2.0 * math.atan2(float(np.linalg.norm(v)), abs(w)))


def test_estimator_on_over_mavlink(tmp_path):
    real_autopilot_factory()
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--estimator", "on", "--speedup", "10", "--log-dir", tmp_path,
                      "--duration", "400", "--rate", "ATTITUDE_QUATERNION=10", port=port, controller=None)
    quats, reports, sys_status = [], [], []
    try:
        wait_started(proc)
        client.wait_heartbeat(30.0)
        ack, texts = client.command_long(ARM, 1.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_FAILED
        assert any(t.startswith("PreArm: ") for t in texts), texts
        # the filter converges after the GPS's first fix (26 s of sim time): EKF_STATUS_REPORT says so
        rep = client.wait("EKF_STATUS_REPORT", 30.0, lambda m: m.flags & mavlink.EKF_POS_HORIZ_ABS)
        assert rep is not None, "no EKF_STATUS_REPORT with a horizontal position"
        deadline = time.monotonic() + 15.0
        while True:
            ack, texts = client.command_long(ARM, 1.0)
            if ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED:
                break
            assert time.monotonic() < deadline, texts
            time.sleep(0.2)
        ack, _ = client.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        end = time.monotonic() + 3.0              # 30 s of flight at 10x
        while time.monotonic() < end:
            m = client.recv(0.1)
            if m is None:
                continue
            t = m.get_type()
            if t == "ATTITUDE_QUATERNION":
                quats.append(m)
            elif t == "EKF_STATUS_REPORT":
                reports.append(m)
            elif t == "SYS_STATUS":
                sys_status.append(m)
    finally:
        code, _, err = stop_sitl(proc)
        client.close()
    assert code == 0, err
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["estimator"] == "on" and info["sensors"] == "modelled"       # on implies modelled
    assert reports and all(r.flags & mavlink.EKF_ATTITUDE for r in reports)
    # (the figures are the square roots of the innovation test ratios, 1 at the gate: in the take-off
    # the velocity's reached 0.9-1.0 in a few of 30 reports, flight by flight, as the wall clock
    # moves the commands' sim times; most stay well below)
    vel = np.array([r.velocity_variance for r in reports])
    pos = np.array([r.pos_horiz_variance for r in reports])
    assert np.percentile(vel, 90) < 0.8 and vel.max() < 1.5 and pos.max() < 1.0
    assert sys_status and all(s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_AHRS for s in sys_status)
    lines = (tmp_path / "truth.csv").read_text().splitlines()
    head = lines[0].split(",")
    rows = {}
    for line in lines[1:]:
        r = dict(zip(head, line.split(",")))
        rows[int(round(float(r["t_s"]) * 1000))] = r
    errs, same = [], []
    for m in quats:
        r = rows.get(m.time_boot_ms)
        if r is None:
            continue
        q_msg = np.array([m.q1, m.q2, m.q3, m.q4])
        q_true = np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])
        q_est = np.array([float(r[k]) for k in ("est_qw", "est_qx", "est_qy", "est_qz")])
        errs.append(_angle_deg(q_msg, q_true))
        same.append(_angle_deg(q_msg, q_est))
    assert len(errs) > 100
    print(f"\nATTITUDE_QUATERNION against the truth over {len(errs)} messages in flight: mean "
          f"{np.mean(errs):.2f} deg, largest {np.max(errs):.2f} deg; against the logged estimate: "
          f"largest {np.max(same):.4f} deg")
    assert max(same) < 0.05                    # the telemetry is the estimate (float32 on the wire)...
    assert np.mean(errs) > 0.05                # ...which is not the truth...
    assert max(errs) < 5.0                     # ...but close to it


def test_px4_persona_sends_estimator_status(tmp_path):
    real_autopilot_factory()
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--estimator", "on", "--persona", "px4", "--speedup", "10",
                      "--no-logs", "--duration", "400", port=port, controller=None)
    try:
        wait_started(proc)
        client.wait_heartbeat(30.0)
        st = client.wait("ESTIMATOR_STATUS", 30.0, lambda m: m.flags & mavlink.ESTIMATOR_POS_HORIZ_ABS)
        assert st is not None, "no ESTIMATOR_STATUS with a horizontal position"
        assert 0.0 < st.pos_horiz_accuracy < 5.0 and st.pos_vert_accuracy > 0.0
        assert not any(m.get_type() == "EKF_STATUS_REPORT" for m in client.seen)    # ArduPilot's, not PX4's
    finally:
        code, _, err = stop_sitl(proc)
        client.close()
    assert code == 0, err



def test_prearm_statustext_is_ardupilots_wording_and_no_report_without_estimator(make_rig):
    """The face's side, on the in-process rig (the test's fake core, no sensor models: the filter never
    aligns): the refusal's STATUSTEXT is ArduPilot's text alone, not prefixed by the command; and
    without the estimator EKF_STATUS_REPORT is not sent, nor available on request."""
    rig = make_rig(options=(("estimator", "on"),))
    ack, texts = rig.client.command_long(ARM, 1.0)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_FAILED
    assert "PreArm: AHRS: EKF3 still initialising" in texts, texts
    assert rig.client.wait("EKF_STATUS_REPORT", 3.0) is not None     # (flags EKF_UNINITIALIZED)
    rig.close()
    plain = make_rig()
    ack, _ = plain.client.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert plain.client.wait("EKF_STATUS_REPORT", 2.0) is None
