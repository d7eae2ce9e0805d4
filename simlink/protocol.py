"""What the two processes and their ground peers agree on: ports, ids, the simulator-clock and
fault-injection commands, and the defaults both sides start from.

Ports follow PX4's SITL scheme for instance I (0, 1, …): the plant binds the simulator link
4560+I; the FC binds its GCS link 18570+I and its API link 14580+I, and sends GCS telemetry to
14550 and API telemetry to 14540+I.  System id 1+I, component MAV_COMP_ID_AUTOPILOT1.
"""
from __future__ import annotations

from simlink import mavlink

SIM_PORT_BASE = 4560       # the plant binds 4560+I
GCS_BIND_BASE = 18570      # the FC's GCS link binds 18570+I
API_BIND_BASE = 14580      # the FC's API link binds 14580+I
API_PEER_BASE = 14540      # … and sends to 14540+I (MAVSDK, offboard scripts)
GCS_PEER_PORT = 14550      # GCS telemetry goes to 127.0.0.1:14550 (QGroundControl, MAVProxy)
LOOPBACK = "127.0.0.1"
DEFAULT_GCS = f"{LOOPBACK}:{GCS_PEER_PORT}"  # where GCS telemetry goes unless --gcs says otherwise


def sim_port(instance: int) -> int:
    return SIM_PORT_BASE + instance


def gcs_bind_port(instance: int) -> int:
    return GCS_BIND_BASE + instance


def api_bind_port(instance: int) -> int:
    return API_BIND_BASE + instance


def api_peer_port(instance: int) -> int:
    return API_PEER_BASE + instance


def system_id(instance: int) -> int:
    return 1 + instance


FC_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
PLANT_SYSID = 1
PLANT_COMPID = 220  # a simulator component; the FC does not check it

# SIM_CLOCK (COMMAND_LONG 31010, MAV_CMD_USER_1): param1 0 hold now, 1 run until simulated time
# param2 (s) then hold, 2 run free.  The FC acks IN_PROGRESS and forwards it to the plant, whose
# ACCEPTED (progress 100, result_param2 = simulated ms) comes when the hold is reached.
SIM_CLOCK = 31010
CLOCK_HOLD, CLOCK_RUN_UNTIL, CLOCK_RUN = 0, 1, 2

# SIM_FAULT (COMMAND_LONG 31011, MAV_CMD_USER_2): param1 kind, param2 motor efficiency 0..1,
# param3 motor 1..4, param4 simulated time (s) to apply it at (NaN or < 0: now).  The FC checks
# it and forwards it to the plant.
SIM_FAULT = 31011
FAULT_MOTOR, FAULT_GYRO_STUCK, FAULT_BARO_FROZEN, FAULT_GPS_LOST, FAULT_CLEAR = range(5)
FAULT_KINDS = ("motor", "gyro_stuck", "baro_frozen", "gps_lost", "clear")  # index = SIM_FAULT param1

# LINK_DATAGRAM (COMMAND_LONG 31012, MAV_CMD_USER_3): param1 the largest UDP datagram (bytes) the
# sender reads, DATAGRAM_MIN..DATAGRAM_MAX.  The FC's coalesced telemetry to that peer then goes
# in datagrams of up to that size; to every other peer in datagrams of up to DATAGRAM_MIN (under
# an Ethernet MTU, and MAVSDK reads 2048 bytes at most).  quad-sitl's client reads 64 KiB.
LINK_DATAGRAM = 31012
DATAGRAM_MIN, DATAGRAM_MAX = 1400, 65000

# the plant's answer to the FC's hello is a HEARTBEAT whose custom_mode carries this bit when its
# lockstep is pipelined (system_status STANDBY while its clock is held, ACTIVE otherwise)
PIPELINED = 1

# HIL_SENSOR fields_updated: which groups of fields a frame carries new samples of
HIL_SENSOR_IMU = (mavlink.HIL_SENSOR_UPDATED_XACC | mavlink.HIL_SENSOR_UPDATED_YACC | mavlink.HIL_SENSOR_UPDATED_ZACC
                  | mavlink.HIL_SENSOR_UPDATED_XGYRO | mavlink.HIL_SENSOR_UPDATED_YGYRO
                  | mavlink.HIL_SENSOR_UPDATED_ZGYRO)
HIL_SENSOR_MAG = mavlink.HIL_SENSOR_UPDATED_XMAG | mavlink.HIL_SENSOR_UPDATED_YMAG | mavlink.HIL_SENSOR_UPDATED_ZMAG
HIL_SENSOR_BARO = (mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE | mavlink.HIL_SENSOR_UPDATED_PRESSURE_ALT
                   | mavlink.HIL_SENSOR_UPDATED_TEMPERATURE)

# PX4's "force" magic for ARM_DISARM param2: arm/disarm despite failed checks
FORCE_MAGIC = 21196

# Vehicles of one world do their slower periodic work on different frames, not all on the same
# one: vehicle k starts its slower sensors (plant: GPS, battery, ESC; k its index in the world)
# and its telemetry streams and heartbeat (FC: k its system id − 1) at phase_us(k) of simulated time.
PHASE_STEP_US, PHASES = 2000, 25  # 0, 2, ... 48 ms


def phase_us(k: int) -> int:
    """Vehicle k's phase (simulated µs) for its slower periodic work (see above)."""
    return (k % PHASES) * PHASE_STEP_US


DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # lat deg, lon deg, alt m AMSL (PX4's Zurich default)

# FC telemetry that has no message of its own in common.xml (no PID_TUNING, no ESC_STATUS): the
# PID terms as one DEBUG_VECT per loop (name, x = P, y = I, z = D).
PID_VECT_NAMES = (b"PIDR", b"PIDP", b"PIDY", b"PIDZ")  # roll, pitch, yaw rate loops; climb rate loop
# The FC's flight array, what its DEBUG_FLOAT_ARRAY stream sends: one message with everything a
# flight recording takes at 50 Hz from the estimator, the controllers and the mixer, where the
# standard messages need eight (ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET,
# POSITION_TARGET_LOCAL_NED, SERVO_OUTPUT_RAW, NAMED_VALUE_FLOAT MIXSAT, and the PID terms and
# RPMs above), and the plant's truth the FC forwards (HIL_STATE_QUATERNION's position as NED from
# the FC's home, which the array carries too, and its attitude); time_usec = the tick's; data
# (float32) in FLIGHT_ARRAY_FIELDS order, indices FA (FA_*: the first of a group the recorder
# reads); a value not known yet (a motor's RPM before its first RAW_RPM, the truth before the
# plant's first) is NaN.
FLIGHT_ARRAY_NAME, FLIGHT_ARRAY_ID = b"FLIGHT", 3
FLIGHT_ARRAY_FIELDS = (
    *(f"pid_{loop}_{k}" for loop in ("roll", "pitch", "yaw", "climb") for k in "pid"),  # PID terms
    "rpm1", "rpm2", "rpm3", "rpm4",             # motor speeds, RPM (the plant's RAW_RPMs)
    "cmd1", "cmd2", "cmd3", "cmd4",             # motor commands 0..1
    "mixsat",                                   # 1: the mixer saturated this tick, else 0
    "roll", "pitch", "yaw",                     # attitude estimate, rad
    "p", "q", "r",                              # body rates, rad/s FRD
    "x", "y", "z",                              # position estimate, m NED from home
    "vx", "vy", "vz",                           # velocity estimate, m/s NED
    "qw_sp", "qx_sp", "qy_sp", "qz_sp",         # attitude setpoint, body → NED
    "p_sp", "q_sp", "r_sp",                     # body-rate setpoint, rad/s FRD
    "thrust",                                   # collective thrust 0..1
    "x_sp", "y_sp", "z_sp",                     # position setpoint, m NED (z = −altitude setpoint)
    "vz_sp",                                    # climb-rate setpoint, m/s NED (down positive)
    "yaw_sp",                                   # heading setpoint, rad
    "x_true", "y_true", "z_true",               # the plant's truth: position, m NED from the FC's home
    "qw_true", "qx_true", "qy_true", "qz_true",  # the plant's truth: attitude, body → NED
    # the FC's home, what the truth's NED is from: latitude and longitude (deg) each as two float32
    # (hi + lo: float32 alone holds a latitude to ~0.4 m), altitude (m AMSL)
    "home_lat_hi", "home_lat_lo", "home_lon_hi", "home_lon_lo", "home_alt",
)
FA = {name: i for i, name in enumerate(FLIGHT_ARRAY_FIELDS)}
FA_PID, FA_RPM, FA_CMD, FA_MIXSAT = FA["pid_roll_p"], FA["rpm1"], FA["cmd1"], FA["mixsat"]
FA_ATT, FA_RATE, FA_POS = FA["roll"], FA["p"], FA["x"]
FA_Q_SP, FA_RATE_SP, FA_POS_SP = FA["qw_sp"], FA["p_sp"], FA["x_sp"]
FA_TRUE_POS, FA_TRUE_Q, FA_HOME = FA["x_true"], FA["qw_true"], FA["home_lat_hi"]
# AUTOPILOT_VERSION of a quad-sitl FC: how a recorder knows it may ask for the flight array
VENDOR_ID, PRODUCT_ID = 0x3185, 0x5153
