"""The flight-controller process: the firmware core behind its MAVLink links.

Links (instance I, all UDP on 127.0.0.1 unless asked):
  simulator link — the FC "connects" to the plant at 127.0.0.1:4560+I (a socket on an ephemeral
    port; it says hello with HEARTBEAT + PARAM_VALUE SYS_LOOP_HZ until frames flow);
  GCS link — binds 127.0.0.1:18570+I, sends telemetry to every --gcs address (default
    127.0.0.1:14550) and to any peer that writes to it;
  API link — binds 127.0.0.1:14580+I, sends to every --api address (default 127.0.0.1:14540+I).

Loop: wait (select) on all sockets; first every datagram from the ground links (so a command
sent while the clock is held takes effect at the next tick), then at most one simulator
datagram: the non-IMU messages go to ``Firmware.handle_sim_message``, HIL_SENSOR ticks the
firmware once and HIL_ACTUATOR_CONTROLS goes back at once.  A repeated time_usec is answered with
the previous output and nothing else in that datagram is used (a re-sent frame).

Parameters persist per instance in ``<state-dir>/params-<I>.json`` (the values set over
MAVLink or loaded from there; written atomically on every change); ``--params FILE`` overrides
are applied after them and are not persisted.
"""
from __future__ import annotations

import json
import os
import select
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from fc_firmware.firmware import Firmware, make_registry  # noqa: E402
from fc_firmware.mavlink_services import (SEV_CRITICAL, SEV_WARNING, SIM_CLOCK, Link, LinkStats,  # noqa: E402
                                          RawFrame, Services, crc16, encode, split_datagram)
from fc_firmware.params import ParamError, ParamRegistry  # noqa: E402

STALL_S = 2.0
FAST_EVERY = 8  # lockstep: ground links and housekeeping once per this many frames at most
GAP_GIVE_UP_S = 0.5  # pipelined: a missing frame not re-sent by then is skipped (logged as stale)
PLANT_RESTART_US = 500_000  # lockstep: a frame this much older than the last tick is a new world
SIM_LOST_S = 0.3  # lockstep, clock running: no frame for this long (wall) means the plant is gone
# lockstep: busy-poll this long for the next frame before blocking (env QUAD_SITL_SPIN_US)
SPIN_S = float(os.environ.get("QUAD_SITL_SPIN_US", "0")) * 1e-6
HELLO_PERIOD_S = 0.5
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
_HSQ = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_LAZY = frozenset((_HSQ,))
_SENSOR = mavlink.MAVLink_hil_sensor_message
_SENSOR_ID, _SENSOR_S, _SENSOR_X = _SENSOR.id, _SENSOR.unpacker, bytes((_SENSOR.crc_extra,))


def _lean_sensor(data: bytes, i: int, ln: int):
    """HIL_SENSOR parsed with struct after its CRC check (None if the CRC is wrong)."""
    end = i + ln - 2
    if crc16(data[i + 1:end] + _SENSOR_X) != (data[end] | data[end + 1] << 8):
        return None
    pl = data[i + 10:end]
    k = len(pl)
    size = _SENSOR_S.size
    return _SENSOR(*_SENSOR_S.unpack(pl + bytes(size - k) if k < size else pl[:size]))


_LEAN_SIM = {_SENSOR_ID: _lean_sensor}


def split_sim_datagram(mav, data: bytes, truth_lazy: bool) -> list | None:
    """``split_datagram`` for the simulator link: HIL_SENSOR parsed lean (CRC, struct) and, with
    truth_lazy, HIL_STATE_QUATERNION left undecoded; other frames through pymavlink.  Same
    result and the same rejections (bad magic, truncated, bad CRC, unknown id: None)."""
    return split_datagram(mav, data, _LAZY if truth_lazy else frozenset(), _LEAN_SIM)


# ====================================================================== parameter files
class ParamFileError(ValueError):
    """A bad --params file: the message names the file and the line or key."""


def load_param_file(path: str | os.PathLike, reg: ParamRegistry | None = None) -> dict[str, float]:
    """Read a parameter-override file: TOML (``NAME = value``, top level or under ``[params]``)
    or text lines ``NAME VALUE`` (also QGC's ``sysid compid NAME VALUE type``; ``#`` comments).
    Every name and value is checked against the firmware's definitions."""
    p = Path(path)
    reg = reg if reg is not None else make_registry()
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ParamFileError(f"{p}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    out: dict[str, float] = {}
    where: dict[str, str] = {}
    if p.suffix.lower() == ".toml":
        try:
            import tomllib
        except ModuleNotFoundError:  # Python < 3.11
            import tomli as tomllib  # type: ignore
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ParamFileError(f"{p}: {e}") from None
        if isinstance(data.get("params"), dict) and len(data) == 1:
            data = data["params"]
        for k, v in data.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParamFileError(f"{p}: key {k}: value must be a number, not {v!r}")
            out[k] = float(v)
            where[k] = f"key {k}"
    else:
        for n, line in enumerate(text.splitlines(), 1):
            s = line.split("#", 1)[0].strip()
            if not s:
                continue
            f = s.replace(",", " ").replace("=", " ").split()
            if len(f) == 5:  # QGC .params: vehicle component name value type
                f = f[2:4]
            if len(f) != 2:
                raise ParamFileError(f"{p}:{n}: expected 'NAME VALUE', got {line.strip()!r}")
            try:
                out[f[0]] = float(f[1])
            except ValueError:
                raise ParamFileError(f"{p}:{n}: {f[0]}: {f[1]!r} is not a number") from None
            where[f[0]] = f"line {n}"
    for k, v in out.items():
        try:
            reg.definition(k).check(v)
        except ParamError as e:
            raise ParamFileError(f"{p}: {where[k]}: {e}") from None
    return out


class ParamStore:
    """The persisted parameter values of one instance (JSON, atomic writes)."""

    def __init__(self, state_dir: str | os.PathLike, instance: int) -> None:
        self.dir = Path(state_dir)
        self.path = self.dir / f"params-{instance}.json"
        self.values: dict[str, float] = {}

    def wipe(self) -> bool:
        try:
            self.path.unlink()
            return True
        except FileNotFoundError:
            return False

    def load(self) -> tuple[dict[str, float], str | None]:
        """Returns (values, problem): a corrupt file is renamed aside and problem says so.
        Temporary files of saves that were interrupted (the process killed) are removed."""
        for stale in self.dir.glob(self.path.name + ".*.tmp"):
            try:
                stale.unlink()
            except OSError:
                pass
        if not self.path.exists():
            return {}, None
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            vals = data["params"] if isinstance(data, dict) and "params" in data else data
            if not isinstance(vals, dict) or not all(isinstance(k, str) and isinstance(v, (int, float))
                                                     and not isinstance(v, bool) for k, v in vals.items()):
                raise ValueError("not a table of numbers")
        except (OSError, ValueError, UnicodeDecodeError) as e:
            n = 1
            while (aside := self.path.with_name(f"{self.path.name}.corrupt-{n}")).exists():
                n += 1
            try:
                os.replace(self.path, aside)
            except OSError:
                aside = None
            return {}, f"stored parameters {self.path} unreadable ({e}); moved to {aside}; using defaults"
        self.values = {k: float(v) for k, v in vals.items()}
        return dict(self.values), None

    def set(self, name: str, value: float, default: float) -> None:
        if value == default:
            self.values.pop(name, None)
        else:
            self.values[name] = value
        self.save()

    def save(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        data = json.dumps({"version": 1, "params": dict(sorted(self.values.items()))}, indent=1)
        fd, tmp = tempfile.mkstemp(prefix=self.path.name + ".", suffix=".tmp", dir=self.dir)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        try:
            dfd = os.open(self.dir, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass


def default_state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "quad-sitl"


# ====================================================================== the process
def _udp(bind: tuple[str, int]) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind(bind)
    s.setblocking(False)
    return s


class FcShell:
    """The FC process loop (see the module docstring)."""

    def __init__(self, fw: Firmware, sysid: int, sim_addr: tuple[str, int], gcs_bind: tuple[str, int],
                 api_bind: tuple[str, int], gcs_peers: list, api_peers: list,
                 home=DEFAULT_HOME, realtime: bool = False, store: ParamStore | None = None,
                 offboard_loss_s: float = 1.0, log=None) -> None:
        self.fw = fw
        self.sysid = sysid
        self.realtime = realtime
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.store = store
        self.sim_addr = sim_addr
        self.sim = _udp((sim_addr[0], 0))
        self.sim_mav = mavlink.MAVLink(None, sysid, 1)
        self.sim_rx_mav = mavlink.MAVLink(None, 0, 0)
        self.sim_stats = LinkStats()
        self.gcs = Link("GCS", _udp(gcs_bind), sysid, gcs_peers)
        self.api = Link("API", _udp(api_bind), sysid, api_peers)
        self.links = [self.gcs, self.api]
        self.svc = Services(fw, self.links, sysid, home, realtime=realtime, persist=self._persist,
                            forward_clock=self._to_plant, offboard_loss_s=offboard_loss_s, log=self.log)
        self.stop = False
        self.frames = 0
        self.resent = 0
        self.last_frame_wall = 0.0
        self.got_frames = False
        self.plant_heard = False  # any datagram from the plant yet
        self.pipelined = False  # the plant said its lockstep is pipelined (HEARTBEAT custom_mode)
        self.spin_s = 0.0 if realtime else SPIN_S
        self._prev_out = None  # pipelined: (time_usec, output) of the tick before the last
        self._fast = 0  # frames taken on the lockstep fast path
        self._gap_t = -1  # pipelined: a frame that came after a missing one, held back
        self._gap_wall = 0.0  # … since this wall time (monotonic s)
        self._rate = (0.0, 0.0, -1)  # loop rate (Hz), the rate before it, time_usec of the change
        self._for_plant: list = []  # commands held until the plant is there (it may start later)
        self.held = False
        self.rt_offset_us = 0  # real time only: FC clock minus plant clock after a sensor gap
        self.rt_last_plant_us = -1  # real time only: the newest plant time_usec used
        self._stall_reported = False
        self._sim_lost = False  # lockstep: the simulator went silent and the firmware was told
        from plant.shell import PeriodStats  # shared with the plant shell (no core depends on it)
        self.period = PeriodStats()  # real time: wall period between ticks on sensor frames
        self.tick_max_s = 0.0  # real time: longest frame-in to output-out
        self.tick_late = 0  # real time: ticks that took longer than a frame period
        self._t_rx = 0.0

    # ------------------------------------------------------------------ plumbing
    def _persist(self, name: str, value: float) -> None:
        if self.store is None:
            return
        try:
            self.store.set(name, value, self.fw.params.definition(name).default)
        except OSError as e:
            self.log(f"fc: cannot store parameters in {self.store.path}: {e}")
            self.svc.statustext(SEV_WARNING, "Parameter storage failed")

    def _to_plant(self, *msgs) -> None:
        if not self.plant_heard and msgs[0].get_type() == "COMMAND_LONG":
            # a clock or fault command before the plant's socket is up would be lost: keep it
            self._for_plant.extend(msgs)
            return
        parts = []
        for msg in msgs:
            parts.append(msg.pack(self.sim_mav))
            self.sim_mav.seq = (self.sim_mav.seq + 1) & 0xFF
            if msg.get_type() == "COMMAND_LONG" and msg.command == SIM_CLOCK and msg.param1 != 0.0:
                self.held = False
                self.last_frame_wall = time.monotonic()
        try:
            self.sim.sendto(b"".join(parts), self.sim_addr)
            self.sim_stats.tx += 1
        except OSError:
            self.sim_stats.tx_errors += 1

    def _try_sim(self) -> bytes | None:
        """One datagram from the simulator link if one is waiting (non-blocking)."""
        try:
            return self.sim.recvfrom(4096)[0]
        except OSError:  # nothing waiting (EAGAIN), interrupted, or the plant is not there (ICMP)
            return None

    def _hello(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                               mavlink.MAV_STATE_STANDBY, 3)
        self._to_plant(hb, self.svc.param_value("SYS_LOOP_HZ"))  # one datagram

    # ------------------------------------------------------------------ simulator link
    def _sim_datagram(self, data: bytes) -> None:
        st = self.sim_stats
        st.rx += 1
        if not self.plant_heard:
            self.plant_heard = True
            if self._for_plant:
                pending, self._for_plant = self._for_plant, []
                self._to_plant(*pending)
        fw = self.fw
        msgs = self.split_sim(data)
        if msgs is None:
            st.rx_bad += 1
            self.svc.extra_errors += 1
            return
        sensor = None
        for m in msgs:
            if m.get_type() == "HIL_SENSOR":
                sensor = m
                break
        if sensor is not None:
            if self.realtime:
                t_plant = int(sensor.time_usec)
                if t_plant <= self.rt_last_plant_us:
                    # overtaken on the way (older than a frame already used): dropped, counted
                    self.sim_stats.rx_stale += 1
                    return
                self.rt_last_plant_us = t_plant
                # after stale ticks (frames stopped) the FC clock ran on: keep it monotonic
                if t_plant + self.rt_offset_us <= fw.last_tick_us:
                    self.rt_offset_us = fw.last_tick_us + 1000 - t_plant
                if self.rt_offset_us:
                    sensor.time_usec = t_plant + self.rt_offset_us
            elif int(sensor.time_usec) == fw.last_tick_us and fw.last_output is not None:
                self.resent += 1
                self._send_output(fw.last_output)
                return
            elif (self.pipelined and fw.last_output is not None
                  and fw.last_tick_us - PLANT_RESTART_US <= int(sensor.time_usec) < fw.last_tick_us):
                # pipelined: the plant re-sent the frame before the last one (its answer was lost),
                # or a frame this FC skipped; answer from the history, else with the newest output
                self.resent += 1
                t = int(sensor.time_usec)
                prev = self._prev_out
                out = prev[1] if prev is not None and prev[0] == t else fw.last_output
                if out.time_usec != t:
                    out = mavlink.MAVLink_hil_actuator_controls_message(t, out.controls, out.mode, out.flags)
                self._send_output(out)
                return
            elif self.pipelined and fw.last_tick_us >= 0 and self._gap(int(sensor.time_usec)):
                st.rx_stale += 1
                return
            elif int(sensor.time_usec) < fw.last_tick_us - PLANT_RESTART_US:
                # the simulated world started again (a restarted plant): so does the firmware
                self.log(f"fc: simulator time went back from {fw.last_tick_us * 1e-6:.3f} s to "
                         f"{int(sensor.time_usec) * 1e-6:.3f} s: the plant restarted; rebooting the firmware")
                fw.reboot()
                self.svc.clock_restarted()
                fw.say(SEV_WARNING, "Simulator restarted: firmware rebooted")
            for m in msgs:
                t = m.get_type()
                if t == "HIL_STATE_QUATERNION":
                    fw.handle_sim_message(m)
                    self.svc.truth = m
                elif t == "RAW":  # truth nobody uses now: kept for REQUEST_MESSAGE
                    self.svc.truth = None
                    self.svc.truth_raw = m
                elif t in ("HIL_GPS", "BATTERY_STATUS"):
                    fw.handle_sim_message(m)
                elif t == "RAW_RPM" and 0 <= m.index < 4:
                    self.svc.rpm[m.index] = m
                elif t == "SYS_STATUS":  # the plant's dropped datagrams on the simulator port
                    self.svc.plant_errors = m.errors_comm
            if not self.got_frames:
                self.got_frames = True
                self.log(f"fc: sensor frames from the plant at {self.sim_addr[0]}:{self.sim_addr[1]}")
            if self.pipelined:
                self._prev_out = (fw.last_tick_us, fw.last_output)
            out = fw.tick(sensor)
            self._send_output(out)
            self.frames += 1
            self.last_frame_wall = time.monotonic()
            if self.realtime:
                now = time.perf_counter()
                dt = 1.0 / fw.params["SYS_LOOP_HZ"]
                self.period.mark(now, dt)
                busy = now - self._t_rx
                if busy > self.tick_max_s:
                    self.tick_max_s = busy
                if busy > dt:
                    self.tick_late += 1
            self._sim_lost = False
            if self._stall_reported:
                self._stall_reported = False
                self.log("fc: sensor frames flowing again")
            self.svc.on_tick(fw.time_us)
            return
        for m in msgs:
            if m.get_type() == "COMMAND_ACK" and m.command == SIM_CLOCK:
                if m.result == mavlink.MAV_RESULT_ACCEPTED and m.progress == 100:
                    self.held = True
                self.svc.clock_ack(m)
            elif m.get_type() == "HEARTBEAT":  # the plant answers our hello
                self.held = m.system_status == mavlink.MAV_STATE_STANDBY
                from plant.shell import PIPE_SPIN_S, PIPELINED, apply_placement
                pipelined = bool(m.custom_mode & PIPELINED) and not self.realtime
                if pipelined != self.pipelined:
                    self.pipelined = pipelined
                    self.spin_s = PIPE_SPIN_S if pipelined else SPIN_S
                    cpu = apply_placement(self.sim_addr[1], self.realtime, pipelined=pipelined, role="fc")
                    self.log(f"fc: {'pipelined' if pipelined else 'strict'} lockstep"
                             f"{'' if cpu is None else f' (on CPU {cpu})'}")

    def _gap(self, t: int) -> bool:
        """Pipelined: True if frame t comes after a missing one and is held back (ticking it now
        would skip a tick; the plant re-sends the missing frame and this one, in order).  The
        frame spacing allowed is 1.5 loop periods, at the slower rate for 0.5 s after a loop-rate
        change; a gap that lasts GAP_GIVE_UP_S of wall time is ticked over."""
        hz = self.fw.params["SYS_LOOP_HZ"]
        rate, before, since = self._rate
        if hz != rate:
            self._rate = (hz, rate or hz, t)
            rate, before, since = self._rate
        slow = min(rate, before) if t - since < 500_000 else rate
        if t - self.fw.last_tick_us <= 1.5e6 / slow:
            return False
        now = time.monotonic()
        if t != self._gap_t:
            self._gap_t, self._gap_wall = t, now
            return True
        return now - self._gap_wall < GAP_GIVE_UP_S

    def split_sim(self, data: bytes) -> list | None:
        """The messages of one simulator-link datagram (truth left undecoded unless the estimator
        uses it: a HIL_STATE_QUATERNION stream decodes the newest one when it is due)."""
        return split_sim_datagram(self.sim_rx_mav, data, not self.fw.est.params.use_truth)

    def encode_output(self, out) -> bytes:
        """HIL_ACTUATOR_CONTROLS → one MAVLink 2 frame (the next sequence number)."""
        return encode(out, self.sim_mav)

    def _send_output(self, out) -> None:
        buf = self.encode_output(out)
        try:
            self.sim.sendto(buf, self.sim_addr)
            self.sim_stats.tx += 1
        except OSError:
            self.sim_stats.tx_errors += 1

    # ------------------------------------------------------------------ ground links
    def _drain_ground(self, link: Link, now: float) -> None:
        sock = link.sock
        st = link.stats
        svc = self.svc
        while True:
            try:
                data, addr = sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors from earlier sends (nobody at a configured address)
                continue
            st.rx += 1
            msgs = split_datagram(link.rx_mav, data)
            if msgs is None:
                if link.signing and link.signature_rejections() > st.rx_unsigned:
                    st.rx_unsigned = link.signature_rejections()
                    svc.unsigned_rejected(link, addr)
                else:
                    st.rx_bad += 1
                continue
            if link.heard(addr, now):
                self.log(f"fc: {link.name} peer {addr[0]}:{addr[1]}")
            for m in msgs:
                st.rx_msgs += 1
                try:
                    svc.handle(link, addr, m, now)
                except Exception as e:  # a bug on one message must not stop the vehicle
                    self.log(f"fc: error handling {m.get_type()} from {addr}: {e!r}")

    # ------------------------------------------------------------------ loop
    def run(self) -> int:
        fw = self.fw
        g, a = self.gcs.sock.getsockname(), self.api.sock.getsockname()
        self.log(f"fc: system {self.sysid}; simulator link to {self.sim_addr[0]}:{self.sim_addr[1]}; "
                 f"GCS link on {g[0]}:{g[1]} → {', '.join(f'{h}:{p}' for h, p in self.gcs.configured) or '-'}; "
                 f"API link on {a[0]}:{a[1]} → {', '.join(f'{h}:{p}' for h, p in self.api.configured) or '-'}"
                 f"{'; real time' if self.realtime else ''}")
        socks = [self.gcs.sock, self.api.sock, self.sim]
        last_hello = 0.0
        last_wall = time.monotonic()
        last_expire = last_wall
        self.last_frame_wall = last_wall
        loop_dt = 1.0 / fw.params["SYS_LOOP_HZ"]
        try:
            while not self.stop:
                timeout = 0.002 if self.svc.param_queue_active() else 0.05
                if self.realtime and self.got_frames:
                    timeout = min(timeout, loop_dt)
                r = ()
                if not self.realtime and self.got_frames and not self.held:
                    # lockstep fast path: the next frame straight off the socket (busy-polled for
                    # spin_s: a blocking wake-up costs ~35 µs), the ground links and the
                    # housekeeping below on every FAST_EVERY-th frame only
                    data = self._try_sim()
                    if data is None and self.spin_s > 0.0:
                        end = time.perf_counter() + self.spin_s
                        while data is None and time.perf_counter() < end:
                            data = self._try_sim()
                    if data is not None:
                        self._t_rx = time.perf_counter()
                        self._sim_datagram(data)
                        self._fast += 1
                        if self._fast % FAST_EVERY:
                            continue
                        timeout = 0.0
                        socks_now = socks[:2]
                    else:
                        socks_now = socks
                else:
                    socks_now = socks
                try:
                    r, _, _ = select.select(socks_now, (), (), timeout)
                except InterruptedError:
                    r = ()
                now = time.monotonic()
                if r:
                    if self.gcs.sock in r:
                        self._drain_ground(self.gcs, now)
                    if self.api.sock in r:
                        self._drain_ground(self.api, now)
                    if self.sim in r:
                        data = self._try_sim()
                        if data is not None:
                            self._t_rx = time.perf_counter()
                            self._sim_datagram(data)
                self.svc.on_wall(now, now - last_wall)
                last_wall = now
                if now - last_expire > 1.0:
                    last_expire = now
                    self.svc.expire_peers(now)
                if not self.got_frames or now - self.last_frame_wall > HELLO_PERIOD_S:
                    if now - last_hello > HELLO_PERIOD_S:
                        last_hello = now
                        self._hello()
                quiet = now - self.last_frame_wall
                if self.realtime and self.got_frames and quiet > fw.params["FS_SENS_TO"]:
                    # frames stopped in real time: keep the loop (and its failsafes) running
                    fw.tick_stale(fw.last_tick_us + int(loop_dt * 1e6))
                    self.svc.on_tick(fw.time_us)
                if (not self.realtime and self.got_frames and not self.held and not self._sim_lost
                        and quiet > SIM_LOST_S):
                    # lockstep: the plant is gone (its frames are re-sent within 50 ms when lost)
                    self._sim_lost = True
                    fw.sim_link_lost(quiet)
                    self.svc.on_tick(fw.time_us)  # says it now (STATUSTEXT), without a frame
                if quiet > STALL_S and not self.held and not self._stall_reported:
                    self._stall_reported = True
                    what = ("no sensor frame from the plant yet" if not self.got_frames
                            else f"no sensor frame for {quiet:.1f} s (last t = {fw.time_us * 1e-6:.3f} s)")
                    self.log(f"fc: {what}: the plant at {self.sim_addr[0]}:{self.sim_addr[1]} stalled or "
                             "is not running (serving the ground links, saying hello)")
        finally:
            self.log(f"fc: stopped at t = {fw.time_us * 1e-6:.3f} s after {self.frames} ticks "
                     f"({self.resent} re-sent frames answered); sim link: {self.sim_stats}; "
                     f"GCS: {self.gcs.stats}; API: {self.api.stats}")
            for s in socks:
                s.close()
            from plant.shell import write_stats
            d = {"mode": "realtime" if self.realtime else "lockstep", "frames": self.frames,
                 "resent": self.resent, "sim_s": fw.time_us * 1e-6}
            if self.realtime:
                d["period"] = self.period.summary()
                d["tick_max_ms"] = self.tick_max_s * 1e3
                d["tick_late"] = self.tick_late
            write_stats("fc", d)
        return 0


def parse_hostport(s: str, what: str) -> tuple[str, int]:
    host, sep, port = str(s).rpartition(":")
    if not sep or not host:
        raise ValueError(f"{what} must be HOST:PORT, not {s!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{what} {s!r}: port must be a number") from None
    if not 0 < p < 65536:
        raise ValueError(f"{what} {s!r}: port out of range")
    try:
        host = socket.gethostbyname(host)
    except OSError:
        raise ValueError(f"{what} {s!r}: unknown host") from None
    return host, p


def main(args) -> int:
    """``quad-sitl fc`` (args from gcs_tools.launcher)."""
    from plant.shell import parse_home  # a pure parser; shared option syntax

    def err(msg: str) -> int:
        print(f"quad-sitl fc: {msg}", file=sys.stderr)
        return 2

    inst = args.instance
    sysid = 1 + inst
    try:
        home = parse_home(args.home)
        gcs = [parse_hostport(x, "--gcs") for x in (args.gcs or ["127.0.0.1:14550"])]
        api = [parse_hostport(x, "--api") for x in (args.api or [f"127.0.0.1:{14540 + inst}"])]
    except ValueError as e:
        return err(str(e))
    reg = make_registry()
    try:
        overrides = load_param_file(args.params, reg) if args.params else {}
    except ParamFileError as e:
        return err(str(e))
    store = ParamStore(args.state_dir or default_state_dir(), inst)
    notes: list[tuple[int, str]] = []
    if args.wipe and store.wipe():
        print(f"quad-sitl fc: stored parameters {store.path} wiped", file=sys.stderr)
    stored, problem = store.load()
    if problem:
        print(f"quad-sitl fc: {problem}", file=sys.stderr)
        notes.append((SEV_CRITICAL, "Stored params corrupt: using defaults"))
    for k, v in stored.items():
        try:
            reg.set(k, v)
        except ParamError as e:
            print(f"quad-sitl fc: stored parameter ignored: {e}", file=sys.stderr)
            store.values.pop(k, None)
    try:
        reg.update(overrides)
    except ParamError as e:  # checked one by one above; a combination problem lands here
        return err(f"{args.params}: {e}")
    fw = Firmware(reg)
    for sev, text in notes:
        fw.say(sev, text)
    sim_port = args.sim_port if args.sim_port is not None else 4560 + inst
    from plant.shell import apply_placement
    apply_placement(sim_port, args.realtime)
    gcs_port = args.gcs_port if args.gcs_port is not None else 18570 + inst
    api_port = args.api_port if args.api_port is not None else 14580 + inst
    try:
        shell = FcShell(fw, sysid, (args.sim_host, sim_port), (args.bind, gcs_port), (args.bind, api_port),
                        gcs, api, home=home, realtime=args.realtime, store=store,
                        offboard_loss_s=args.com_of_loss_t)
    except OSError as e:
        print(f"quad-sitl fc: cannot bind the GCS/API ports {args.bind}:{gcs_port}/{api_port}: {e.strerror}",
              file=sys.stderr)
        return 1
    if getattr(args, "signing_key", None):
        from simlink.signing import SigningKeyError, load_signing_key
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as e:
            return err(str(e))
        shell.gcs.enable_signing(key, 1)
        shell.api.enable_signing(key, 2)
        shell.log("fc: MAVLink 2 signing on the GCS and API links: unsigned commands are refused")

    def _stop(signum, frame):
        shell.stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    from plant.shell import freeze_heap, realtime_priority
    if args.realtime:
        shell.log(f"fc: real time, {realtime_priority()}")
    freeze_heap()
    return shell.run()
