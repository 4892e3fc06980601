"""The control law below the outer loop's phase logic (thesis section 5, inner levels).

The acting gain sets and their airspeed weights, the reference trim at the reference speed
(attitude by slerp), each set's LQR action on its own error and the saturation with
attitude-priority desaturation of the rotor groups, in one compiled call
(:func:`control_law`); :mod:`autopilot.core` holds the phase logic that feeds it.  Kept apart
from the phase logic so that the mode logic can change without recompiling the kernels.
"""
from __future__ import annotations

import math

import numpy as np

from sitl._jit import njit
from sitl.physics.rigid_body import quat_multiply, quat_to_dcm_into

from autopilot.guidance import _limit_attitude, _times_exp, quat_yaw
from autopilot.design.linearise import _error           # the compiled error-state kernel behind error_state()

#: the widest clip (m) of an axial set's height error when the vehicle has sunk (``sink_m``):
#: the height the envelope's hover carrot keeps of a larger error (core.HOVER_HEIGHT_CARROT_M)
SINK_CLIP_MAX_M = 3.0


def blend_weights(airspeeds, v: float) -> np.ndarray:
    """Piecewise-linear (hat-function) weights of sets designed at ``airspeeds`` at airspeed ``v``."""
    a = np.asarray(airspeeds, float)
    order = np.argsort(a)
    w = np.zeros(len(a))
    s = a[order]
    if v <= s[0]:
        w[order[0]] = 1.0
    elif v >= s[-1]:
        w[order[-1]] = 1.0
    else:
        j = int(np.searchsorted(s, v)) - 1
        f = (v - s[j]) / (s[j + 1] - s[j])
        w[order[j]] = 1.0 - f
        w[order[j + 1]] = f
    return w


@njit
def _blended_lqr_into(x, xr, K, clip, w, dx, u):
    """``u -= w K clip(x (-) xr)``: one gain set's LQR action added to ``u`` (compiled; the
    error state of :func:`autopilot.design.linearise.error_state`, clipped to +-``clip``)."""
    _error(x, xr, dx)
    for j in range(dx.shape[0]):
        if dx[j] > clip[j]:
            dx[j] = clip[j]
        elif dx[j] < -clip[j]:
            dx[j] = -clip[j]
    for k in range(u.shape[0]):
        acc = 0.0
        for j in range(dx.shape[0]):
            acc += K[k, j] * dx[j]
        u[k] -= w * acc


def rotor_groups(vehicle) -> np.ndarray:
    """Group number of each rotor (-1: none): rotors sharing a thrust axis, in groups of three
    or more (they steer the vehicle by differential thrust)."""
    axes = [np.asarray(r.axis, float) / np.linalg.norm(r.axis) for r in vehicle.params.rotors]
    group = -np.ones(len(axes), np.int64)
    n = 0
    for i, a in enumerate(axes):
        if group[i] >= 0:
            continue
        members = [j for j in range(len(axes)) if group[j] < 0 and float(axes[j] @ a) > 0.999]
        if len(members) >= 3:
            group[members] = n
            n += 1
    return group


@njit
def _desaturate(u, u_ff, group, bus_V, spin, yaw_first):
    """Attitude-priority desaturation of the rotor groups, in place (as ArduPilot's mixer).

    A group whose commands leave ``0..bus_V`` gives up, first, as much of its reaction-torque
    (yaw) part as it must to fit at its mean, when ``yaw_first[g]``: the group's axis is near
    the vertical, where that part turns the heading (the tail-sitter on the wing rolls with it,
    and keeps it).  What still does not fit is shifted back into the range as a whole, so its
    differential (steering) part is kept and collective thrust is given up; a spread wider than
    the range is scaled about its centre.  Only groups meant to run (positive feed-forward: not
    the plane's lift rotors in cruise) are touched.  Why: a tail-sitter braking on its rotors
    drove two of them to 0 V and lost roll and yaw with them; a quadplane taking off in
    turbulence held its heading with two rotors at 0 V, and the shift that kept that yaw
    climbed it at twice the asked rate and took its pitch authority (it tumbled).

    ``spin`` is each rotor's spin (+-1: its yaw pattern), ``yaw_first`` one flag per group.
    """
    for g in range(group.shape[0]):
        n = 0
        mean_ff = 0.0
        lo, hi, mean, yaw = 1e300, -1e300, 0.0, 0.0
        for k in range(group.shape[0]):
            if group[k] == g:
                n += 1
                mean_ff += u_ff[k]
                mean += u[k]
                lo = min(lo, u[k])
                hi = max(hi, u[k])
        if n == 0:
            break
        if mean_ff <= 0.0 or (lo >= 0.0 and hi <= bus_V):
            continue
        mean /= n
        if yaw_first[g] and 0.0 <= mean <= bus_V:
            for k in range(group.shape[0]):
                if group[k] == g:
                    yaw += (u[k] - mean) * spin[k]
            yaw /= n
            # u_k(lam) = a_k + lam b_k (lam: the fraction of the yaw part kept): the largest lam
            # in [0, 1] with every command in range; 0 if even that does not fit
            lam = 1.0
            for k in range(group.shape[0]):
                if group[k] == g:
                    b = yaw * spin[k]
                    a = u[k] - b
                    if a < 0.0 or a > bus_V:
                        lam = 0.0
                    elif b > 0.0:
                        lam = min(lam, (bus_V - a) / b)
                    elif b < 0.0:
                        lam = min(lam, a / -b)
            lam = max(lam, 0.0)
            lo, hi = 1e300, -1e300
            for k in range(group.shape[0]):
                if group[k] == g:
                    u[k] -= (1.0 - lam) * yaw * spin[k]
                    lo = min(lo, u[k])
                    hi = max(hi, u[k])
        shift, scale, centre = 0.0, 1.0, mean
        if hi - lo > bus_V:
            scale = bus_V / (hi - lo)
            shift = 0.5 * bus_V - mean
        elif lo < 0.0:
            shift = -lo
        elif hi > bus_V:
            shift = bus_V - hi
        if shift != 0.0 or scale != 1.0:
            for k in range(group.shape[0]):
                if group[k] == g:
                    u[k] = centre + shift + (u[k] - centre) * scale


@njit
def _blend_pair(speeds, idx, n, v):
    """The (at most two) gain sets acting at blend airspeed ``v`` among ``n`` sets with sorted
    design airspeeds ``speeds[:n]`` and set numbers ``idx[:n]``: ``(w0, i0, w1, i1)`` in file
    order (index -1: none), piecewise-linear as :func:`blend_weights`; a zero weight drops its set."""
    if v <= speeds[0]:
        return 1.0, idx[0], 0.0, -1
    if v >= speeds[n - 1]:
        return 1.0, idx[n - 1], 0.0, -1
    i = 0
    while i < n and speeds[i] < v:       # bisect_left
        i += 1
    j = max(i - 1, 0)
    f = (v - speeds[j]) / (speeds[j + 1] - speeds[j])
    wa, ia, wb, ib = 1.0 - f, idx[j], f, idx[j + 1]
    if not wa > 0.0:                     # (NaN too: no set)
        wa, ia, wb, ib = wb, ib, 0.0, -1
        if not wa > 0.0:
            return 0.0, -1, 0.0, -1
    elif not wb > 0.0:
        wb, ib = 0.0, -1
    if ib >= 0 and ib < ia:
        return wb, ib, wa, ia
    return wa, ia, wb, ib


@njit(inline="always")
def _bracket(v, speeds):
    """Where speed ``v`` falls among the sorted ``speeds``: ``(j, k, f)``, the value there is
    ``(1 - f)`` times entry ``j`` plus ``f`` times entry ``k = j + 1``; outside them (or NaN) the
    end entry, ``j == k`` and ``f`` 0."""
    n = speeds.shape[0]
    if not (speeds[0] < v < speeds[n - 1]):
        k = 0 if v <= speeds[0] else n - 1
        return k, k, 0.0
    j = 0
    while j + 2 < n and speeds[j + 1] <= v:   # bisect_right - 1
        j += 1
    return j, j + 1, (v - speeds[j]) / (speeds[j + 1] - speeds[j])


@njit
def _trim_at(v, speeds, xs, us, logs, x_out, u_out):
    """The reference trim at speed ``v`` into ``x_out``, ``u_out``: linear between the trims at
    the sorted ``speeds`` (the attitude by slerp, ``q_a exp(f log(q_a^-1 q_b))`` with the pair's
    rotation vector ``logs[j]``), the end trims outside them."""
    j, k, f = _bracket(v, speeds)
    if j == k:
        x_out[:] = xs[k]
        u_out[:] = us[k]
        return
    for i in range(x_out.shape[0]):
        x_out[i] = (1.0 - f) * xs[j, i] + f * xs[j + 1, i]
    for i in range(u_out.shape[0]):
        u_out[i] = (1.0 - f) * us[j, i] + f * us[j + 1, i]
    _times_exp(xs[j, 6:10], f * logs[j, 0], f * logs[j, 1], f * logs[j, 2], x_out[6:10])


@njit
def _climb_at(v, gamma, speeds, dxs, dus, rots, x_ref, u_ref):
    """The trim ``x_ref``, ``u_ref`` at speed ``v`` turned onto the flight-path angle ``gamma``
    (rad), in place: plus ``gamma`` times the climb slopes at ``v`` (linear between the sorted
    ``speeds``, the end ones outside them), the attitude turned by ``gamma`` times the slope's
    rotation vector (body axes)."""
    j, k, f = _bracket(v, speeds)
    for i in range(x_ref.shape[0]):
        if i < 6 or i >= 10:
            x_ref[i] += gamma * ((1.0 - f) * dxs[j, i] + f * dxs[k, i])
    for i in range(u_ref.shape[0]):
        u_ref[i] += gamma * ((1.0 - f) * dus[j, i] + f * dus[k, i])
    r0 = gamma * ((1.0 - f) * rots[j, 0] + f * rots[k, 0])
    r1 = gamma * ((1.0 - f) * rots[j, 1] + f * rots[k, 1])
    r2 = gamma * ((1.0 - f) * rots[j, 2] + f * rots[k, 2])
    _times_exp(x_ref[6:10], r0, r1, r2, x_ref[6:10])      # (reads the quaternion before writing it)


def _pack_tables(floats, ints):
    """Arrays packed into one float64 and one int64 array, ``(fa, ia)``, for a compiled kernel:
    a call unpacks each array argument separately, a few hundred ns apiece (13 of them cost
    more than the control law's arithmetic).  ``ia`` starts with four numbers per array, in
    the order given (floats, then ints): its offset (into ``fa`` or ``ia``) and its shape,
    padded with 1s to three dimensions; :func:`_segment` reads one back."""
    arrays = [np.asarray(a, float) for a in floats] + [np.asarray(a, np.int64) for a in ints]
    header = np.zeros(4 * len(arrays), np.int64)
    fo, io = 0, header.size
    for j, a in enumerate(arrays):
        if a.ndim > 3:
            raise ValueError(f"array {j}: at most 3 dimensions, got {a.shape}")
        header[4 * j] = fo if j < len(floats) else io
        header[4 * j + 1:4 * j + 4] = a.shape + (1,) * (3 - a.ndim)
        if j < len(floats):
            fo += a.size
        else:
            io += a.size
    fa = np.concatenate([a.ravel() for a in arrays[:len(floats)]] or [np.zeros(0)])
    ia = np.concatenate([header] + [a.ravel() for a in arrays[len(floats):]])
    return fa, ia


@njit(inline="always")
def _segment(arena, ia, j):
    """Array ``j`` of :func:`_pack_tables`, flat (a view of ``arena``: ``fa`` or ``ia``)."""
    o = ia[4 * j]
    return arena[o:o + ia[4 * j + 1] * ia[4 * j + 2] * ia[4 * j + 3]]


@njit(inline="always")
def _segment2(arena, ia, j):
    """Array ``j`` of :func:`_pack_tables` as a 2-D view."""
    return _segment(arena, ia, j).reshape((ia[4 * j + 1], ia[4 * j + 2]))


@njit
def _control_law(x, wind_ned, fa, ia, t0, t1, t2, heading_ref, v_ref, v_blend, v_ff, flags, att_lim, kp, carrot,
                 bus_V, h_auth, gamma, yaw_rate, sink_m=0.0):
    """The control law below the outer loop's phase logic (compiled): the axial carrot, the
    acting gain sets and their weights, the reference trim at ``v_ref``, each set's reference
    and LQR action ``-w K clip(x (-) x_ref_i)`` added to the feed-forward, and the saturation.

    ``v_ff`` (m/s): below ``v_ref``, the lift rotors' feed-forward is the trim's at ``v_ff`` where
    other rotors propel (the state reference stays the trim at ``v_ref``).  ``(t0, t1, t2)`` is the
    vector to the goal (NED, m); ``flags`` bit 0: on the wing (departing or forward), bit 1: the
    *stop* sets (else *start*), bit 2: axial sets only, bit 3: hovering in a wind (the reference
    is the hover trims' at ``v_ref``, the air's speed past the nose: ``hover_*`` of the tables,
    the trims continued from the hover, not the level trims' of the wing).  The carrot is
    the goal at most ``carrot`` (m) away, the axial velocity reference ``kp`` (1/s) times the
    way to it.  ``x_ref`` is the trim at ``v_ref``; its attitude, turned to ``heading_ref``, is
    moved at most ``att_lim`` (rad) from the current one (:func:`limit_attitude`).  An axial set
    follows the carrot (position, and velocity in axial flight), a wing-borne set holds the
    goal's height (within 3 m) and the trim airspeed (the wind added: the plant's velocity is
    inertial).  ``h_auth`` (0..1) is the axial sets' horizontal authority: their horizontal
    position error is scaled by it and their horizontal velocity reference moved from the carrot's
    towards the velocity flown, so that at 0 they hold the attitude and let the vehicle drift
    (near the ground in a take-off: a lean against a gust put a wing tip on the ground).
    ``gamma`` (rad, climb positive) is the flight-path angle through the air the reference is
    trimmed for: the level trim plus ``gamma`` times its slope at ``v_ref``
    (:func:`autopilot.design.schedule.climb_slopes`: attitude pitched up with the path, thrust
    and surfaces), the body-axes velocity (the angle of attack) unchanged; 0 is the level trim.
    ``yaw_rate`` (rad/s, about the vertical) is the rate the reference heading turns at: the
    sets' body-rate reference (0: the trim's), so that an LQR turns the vehicle with its
    reference rather than chase it on its clipped heading error alone.
    ``sink_m`` (m, >= 0) is how far the vehicle has sunk below the height it may not go under
    (:meth:`autopilot.core.Autopilot._sink_m`): the axial sets' height error is clipped that
    much wider, at most ``SINK_CLIP_MAX_M``, so their authority grows with the sink.
    ``fa``, ``ia`` are :meth:`Autopilot._law_tables` (:func:`_pack_tables`).  Returns the input vector: motor
    voltages in ``[0, bus_V]``, then the servo commands within their travel.
    """
    K = _segment(fa, ia, 0).reshape((ia[1], ia[2], ia[3]))
    clip = _segment2(fa, ia, 1)
    set_speeds = _segment2(fa, ia, 2)
    trim_speeds = _segment(fa, ia, 3)
    trim_x = _segment2(fa, ia, 4)
    trim_u = _segment2(fa, ia, 5)
    trim_logs = _segment2(fa, ia, 6)
    servo_lo = _segment(fa, ia, 7)
    servo_hi = _segment(fa, ia, 8)
    spin = _segment(fa, ia, 9)
    group_axis = _segment2(fa, ia, 10)
    climb_dx = _segment2(fa, ia, 11)
    climb_du = _segment2(fa, ia, 12)
    climb_rot = _segment2(fa, ia, 13)
    hover_speeds = _segment(fa, ia, 14)
    hover_x = _segment2(fa, ia, 15)
    hover_u = _segment2(fa, ia, 16)
    hover_logs = _segment2(fa, ia, 17)
    axial = _segment(ia, ia, 18)
    set_idx = _segment2(ia, ia, 19)
    set_n = _segment(ia, ia, 20)
    group = _segment(ia, ia, 21)
    forward = (flags & 1) != 0
    key = (flags >> 1) & 3
    w0, i0, w1, i1 = _blend_pair(set_speeds[key], set_idx[key], set_n[key], v_blend)
    x_ref = np.empty(x.shape[0])
    u_ff = np.empty(trim_u.shape[1])
    if (flags & 8) != 0:
        # hovering in a wind: the trim continued from the hover at the air's speed past the nose
        _trim_at(v_ref, hover_speeds, hover_x, hover_u, hover_logs, x_ref, u_ff)
    else:
        _trim_at(v_ref, trim_speeds, trim_x, trim_u, trim_logs, x_ref, u_ff)
    if gamma != 0.0 and (flags & 8) == 0:
        _climb_at(v_ref, gamma, trim_speeds, climb_dx, climb_du, climb_rot, x_ref, u_ff)
    nr = group.shape[0]
    if v_ff < v_ref:
        # the lift rotors' feed-forward of the slower trim, where other rotors propel (their state
        # is not used: the reference stays at v_ref)
        propelled = False
        for k in range(nr):
            propelled = propelled or group[k] < 0
        if propelled:
            u_slow = np.empty(u_ff.shape[0])
            _trim_at(v_ff, trim_speeds, trim_x, trim_u, trim_logs, np.empty(x.shape[0]), u_slow)
            for k in range(nr):
                if group[k] >= 0:
                    u_ff[k] = u_slow[k]

    down_ref = x[2] + min(3.0, max(-3.0, t2))
    d = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if d > carrot:
        f = carrot / d
        t0, t1, t2 = t0 * f, t1 * f, t2 * f
    p0, p1, p2 = x[0] + t0, x[1] + t1, x[2] + t2
    if forward:
        v0, v1, v2 = math.cos(heading_ref) * v_ref, math.sin(heading_ref) * v_ref, kp * t2
    else:
        v0, v1, v2 = kp * t0, kp * t1, kp * t2

    ne = x.shape[0] - 2
    q_ref = _limit_attitude(x[6:10], quat_multiply(quat_yaw(heading_ref), x_ref[6:10]), att_lim)
    R_now = np.empty((3, 3))
    quat_to_dcm_into(x[6], x[7], x[8], x[9], R_now)
    ch = math.cos(heading_ref)
    sh = math.sin(heading_ref)
    u = u_ff.copy()
    dx = np.empty(ne)
    xr = np.empty(x.shape[0])
    for i, w in ((i0, w0), (i1, w1)):
        if i < 0:
            continue
        xr[:] = x_ref
        xr[6:10] = q_ref
        if axial[i]:
            # the sets are designed at heading 0: their gains read the horizontal position
            # error in axes turned by the reference heading (read in north/east, a vehicle
            # hovering facing south held a 1-2 m offset from the target)
            en = h_auth * (x[0] - p0)
            ee = h_auth * (x[1] - p1)
            xr[0] = x[0] - (ch * en + sh * ee)
            xr[1] = x[1] - (ch * ee - sh * en)
            xr[2] = p2
            if not forward:
                # the plant's velocity is in the current body axes: so is the reference (in the
                # reference's axes it mixed attitude error into velocity error and made a limit
                # cycle of diagonal climbing hops)
                c0, c1 = v0, v1
                if h_auth < 1.0:
                    c0 = h_auth * v0 + (1.0 - h_auth) * (R_now[0, 0] * x[3] + R_now[0, 1] * x[4] + R_now[0, 2] * x[5])
                    c1 = h_auth * v1 + (1.0 - h_auth) * (R_now[1, 0] * x[3] + R_now[1, 1] * x[4] + R_now[1, 2] * x[5])
                for a in range(3):
                    xr[3 + a] = R_now[0, a] * c0 + R_now[1, a] * c1 + R_now[2, a] * v2
        else:
            xr[0] = x[0]
            xr[1] = x[1]
            xr[2] = down_ref
            for a in range(3):
                xr[3 + a] = x_ref[3 + a] + (R_now[0, a] * wind_ned[0] + R_now[1, a] * wind_ned[1]
                                            + R_now[2, a] * wind_ned[2])
        if yaw_rate != 0.0:
            for a in range(3):
                xr[10 + a] += R_now[2, a] * yaw_rate
        ci = clip[i]
        if sink_m > 0.0 and axial[i]:
            ci = ci.copy()
            ci[2] = max(ci[2], min(ci[2] + sink_m, SINK_CLIP_MAX_M))
        _blended_lqr_into(x, xr, K[i], ci, w, dx, u)
    # a group gives up its yaw first where its axis is near the vertical (45 deg)
    yaw_first = np.empty(group.shape[0], np.bool_)
    for g in range(group.shape[0]):
        up = R_now[2, 0] * group_axis[g, 0] + R_now[2, 1] * group_axis[g, 1] + R_now[2, 2] * group_axis[g, 2]
        yaw_first[g] = abs(up) > 0.7071
    _desaturate(u, u_ff, group, bus_V, spin, yaw_first)
    for k in range(nr):
        u[k] = min(max(u[k], 0.0), bus_V)
    for k in range(u.shape[0] - nr):
        u[nr + k] = min(max(u[nr + k], servo_lo[k]), servo_hi[k])
    return u
