"""The estimator's failsafes: the estimate's figures too large, and the GPS lost (dead reckoning).

:class:`EstimatorFailsafe` is checked every controller tick while the autopilot flies on its
estimate (``python -m sitl --estimator on``, ``autopilot.fly(..., estimator=True)``), at 10 Hz as
ArduCopter's ``ekf_check``, and acts through the core (:meth:`autopilot.core.Autopilot.estimator_failsafe`,
``dead_reckoning``, ``dead_reckoning_timeout``), with the core's parameters:

* **Estimator failsafe** (``FS_EKF_ACTION``, ``FS_EKF_THRESH``; ArduCopter's rule): each check counts
  the figures at or above the threshold, a figure being the square root of a test ratio as
  EKF_STATUS_REPORT reports it: the magnetometer's, the GPS velocity's (2 at twice the threshold)
  and the GPS position's. Two or more make the check bad; ten bad checks in a row (1 s; a good check
  takes one off the count) trigger it once: STATUSTEXT "EKF variance", then the action (land). When
  the count is back to 0, "EKF failsafe cleared" (the mode it chose stays).
* **GPS loss** (``FS_DR_ENABLE``, ``FS_DR_TIMEOUT``): armed, with the position initialised, and the GPS
  without a 3-D fix or no GPS position fused within the estimator's ``aiding_timeout_s``, the
  estimate is dead-reckoned: "Dead Reckoning started"; the autopilot flies on (a hold holds on the
  dead-reckoned estimate: its attitude and altitude are held, its position drifts with the estimate's
  error). When the GPS position is fused again: "Dead Reckoning stopped". Dead reckoning for
  ``FS_DR_TIMEOUT`` seconds triggers ``FS_DR_ENABLE``'s action (land), once per loss.

Disarmed, nothing is checked and the state is cleared.
"""
from __future__ import annotations

import math

__all__ = ["EstimatorFailsafe", "variance_figures"]

#: checks a second, and bad checks in a row that trigger the failsafe (ArduCopter: 10 Hz, 10)
CHECK_HZ = 10.0
CHECK_ITERATIONS = 10


def variance_figures(status) -> tuple[float, float, float]:
    """``(mag, velocity, position)``: the square roots of the test ratios (EKF_STATUS_REPORT's)."""
    r = lambda v: math.sqrt(max(0.0, float(v)))          # noqa: E731
    return r(status.mag_test_ratio), r(status.velocity_test_ratio), r(status.position_test_ratio)


class EstimatorFailsafe:
    """The estimator and dead-reckoning failsafes (see the module notes)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._next_t = None
        #: bad checks counted (0 .. CHECK_ITERATIONS)
        self.fail_count = 0
        #: the estimator failsafe has triggered and not cleared
        self.bad_variance = False
        #: since when the estimate is dead-reckoned (None: it is not)
        self.dr_since_s = None
        self.dr_timed_out = False

    def check(self, t_s: float, estimator, core) -> None:
        """One tick: check at 10 Hz (``estimator``: an :class:`~autopilot.estimation.onboard.OnboardEstimator`,
        ``core``: the :class:`~autopilot.core.Autopilot` flying on it)."""
        if self._next_t is not None and t_s < self._next_t - 1e-9:
            return
        self._next_t = t_s + 1.0 / CHECK_HZ
        if not core.armed:
            self.reset()
            self._next_t = t_s + 1.0 / CHECK_HZ
            return
        st = estimator.status()
        if not (st.aligned and st.position_initialised):
            return
        p = core.p
        thresh = float(p.fs_ekf_thresh)
        if thresh > 0.0:
            mag, vel, pos = variance_figures(st)
            over = (mag >= thresh) + (2 if vel >= 2.0 * thresh else 1 if vel >= thresh else 0) + (pos >= thresh)
            if over >= 2:
                if self.fail_count < CHECK_ITERATIONS:
                    self.fail_count += 1
                if self.fail_count >= CHECK_ITERATIONS and not self.bad_variance:
                    self.bad_variance = True
                    core.estimator_failsafe(f"variances too high (mag {mag:.2f}, vel {vel:.2f}, pos {pos:.2f})")
            elif self.fail_count > 0:
                self.fail_count -= 1
                if self.fail_count == 0 and self.bad_variance:
                    self.bad_variance = False
                    core.estimator_failsafe_cleared()
        dr = not estimator.gps_healthy() or not st.aiding_position
        if dr and self.dr_since_s is None:
            self.dr_since_s = t_s
            core.dead_reckoning(True)
        elif not dr and self.dr_since_s is not None:
            self.dr_since_s = None
            self.dr_timed_out = False
            core.dead_reckoning(False)
        if dr and not self.dr_timed_out and t_s - self.dr_since_s >= float(p.fs_dr_timeout_s) - 1e-9:
            self.dr_timed_out = True
            core.dead_reckoning_timeout(t_s - self.dr_since_s)

    @property
    def dead_reckoning(self) -> bool:
        """The estimate is dead-reckoned now."""
        return self.dr_since_s is not None
