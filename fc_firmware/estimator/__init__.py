"""State estimator: attitude, altitude/vertical speed and local horizontal position.

Frames: world NED (x north, y east, z down), body FRD.  Attitude quaternion (w, x, y, z),
body-to-world (v_world = R(q) v_body).  Euler angles roll/pitch/yaw are ZYX, for display only.
Units: rad, rad/s, m, m/s, m/s^2; magnetometer in any unit (only its direction is used).

Three loosely coupled filters on one state struct, all stepped by :meth:`Estimator.update`
with dt as an argument:

* ``attitude``: Mahony complementary filter on SO(3) with gyro-bias estimation and alignment.
* ``vertical``: third-order baro + accelerometer complementary filter (z, vz, accel bias).
* ``horizontal``: north/east position and velocity from GPS, propagated with the accelerometer.

After an impact: a still vehicle whose accelerometer is more than ATT_RST_ANG from the estimated
down direction for 0.2 s is re-levelled from it (and z, vz reset to the baro's); an IMU shock
beyond the accelerometer's range makes the vertical filter trust the baro 4x more for 2 s; the
last shock's time and the vertical speed before it are in the status (the crash detector's input).

``core`` holds :class:`Estimator` (input validation, the tick, the status), ``params`` the
parameter table and fixed constants, ``state`` the state and status structs.

Non-finite or out-of-range samples (|gyro| >= 50 rad/s, |f| >= 400 m/s^2, |alt| >= 1e5 m, ...)
never enter a filter state: they are skipped and counted per sensor.  dt <= 0, > 1 s or
non-finite skips the tick (counted); dt above 0.05 s advances the clock but integrates 0.05 s.
With EKF_USE_TRUTH = 1 the outputs are the truth given by :meth:`Estimator.set_truth` (for
controller studies); the filters keep running underneath so switching back is seamless.
"""
from fc_firmware.estimator.core import Estimator
from fc_firmware.estimator.params import PARAMS, EstimatorParams, G
from fc_firmware.estimator.state import EstimatorState, EstimatorStatus

__all__ = ["Estimator", "EstimatorParams", "EstimatorState", "EstimatorStatus", "G", "PARAMS"]
