"""The FC's streams are packed from their fields, without pymavlink message objects
(``Services._stream``, ``simlink.codec.encode_args``), and the plant's truth is passed on as its
bytes (``simlink.codec.reframe``): byte for byte what pymavlink makes of the same messages, for
every stream the FC provides, from the state of a hovering vehicle."""
from test_telemetry_arrays import hovering

from fc_firmware.mavlink.link import DEFAULT_RATES, Link
from gcs_tools.recorder import STREAMS_HZ
from simlink import mavlink as M
from simlink.codec import RawFrame


def _stream_ids():
    ids = set(DEFAULT_RATES) | {getattr(M, "MAVLINK_MSG_ID_" + n) for n in STREAMS_HZ}
    return sorted(ids - {M.MAVLINK_MSG_ID_SYSTEM_TIME})  # its wall-clock field differs call to call


def test_streams_packed_from_fields_are_pymavlinks_bytes():
    s, svc = hovering(seed=5)
    truth = M.MAVLink_hil_state_quaternion_message(
        s.fw.time_us, [0.999, 0.01, -0.02, 0.03], 0.1, -0.2, 0.3, 470000000, 80000000, 488500, 12, -3, 40,
        100, 200, 5, -7, -9800)
    plant = M.MAVLink(None, 1, 200)
    svc.truth, svc.truth_raw = None, RawFrame(truth.id, bytes(truth.pack(plant)), plant)
    lean = Link("api", None, 1, [])
    ref = M.MAVLink(None, 1, lean.mav.srcComponent)
    checked = 0
    for mid in _stream_ids():
        bufs = []
        svc._stream(lean, mid, bufs)
        want = svc.build(mid)
        if want is None:
            assert bufs == [], mid
            continue
        want = want if isinstance(want, list) else [want]
        packed = []
        for k, m in enumerate(want):  # pymavlink's send() advances seq, not pack()
            ref.seq = (lean.mav.seq - len(bufs) + k) & 0xFF
            packed.append(bytes(m.pack(ref)))
        assert bufs == packed, M.mavlink_map[mid].msgname
        checked += 1
    assert checked >= 18
    # the truth went on as its bytes: the plant's payload, with the FC's seq, system and component
    bufs = []
    svc.truth = None
    svc._stream(lean, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, bufs)
    back = M.MAVLink(None, 0, 0).decode(bytearray(bufs[0]))
    assert back.get_srcComponent() == lean.mav.srcComponent and back.alt == 488500 and back.zacc == -9800
    # a frame whose CRC fails is not passed on: it is decoded (and so dropped) as before
    bad = bytearray(svc.truth_raw.data)
    bad[12] ^= 0xFF
    svc.truth, svc.truth_raw = None, RawFrame(truth.id, bytes(bad), plant)
    bufs = []
    svc._stream(lean, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, bufs)
    assert bufs == []
