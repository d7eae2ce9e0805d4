"""Plant core + firmware core stepped together in one process (no sockets).

The glue passes the messages that travel over UDP between the two processes: the plant's
sensor frame into the firmware (HIL_SENSOR in one reused ``simlink.codec.SensorFrame``, as the
FC's shell reads it, with the plant's float64 values; HIL_GPS and BATTERY_STATUS when due, and
HIL_STATE_QUATERNION truth, as pymavlink objects), HIL_ACTUATOR_CONTROLS back.  One firmware
tick per frame at SYS_LOOP_HZ; the plant integrates the frame in 1 kHz (or finer) substeps.
"""
from __future__ import annotations

import math
from typing import Callable

from fc_firmware.firmware import Firmware, make_registry
from fc_firmware.params import ParamRegistry
from plant.aero import Wind
from plant.airframe import Airframe
from plant.sim import Plant
from simlink.codec import SensorFrame


class InProcessSim:
    """A vehicle in one process.  ``step()`` = one firmware tick + one plant frame."""

    def __init__(self, seed: int = 0, noise: bool = True, loop_hz: int | None = None,
                 physics_hz: float = 1000.0, airframe: Airframe | None = None,
                 params: dict | None = None, ideal_voltage: float | None = None,
                 wind: Wind | None = None, truth: bool = False, timer=None) -> None:
        reg: ParamRegistry = make_registry()
        if params:
            reg.update(params)
        if loop_hz is not None:
            reg.set("SYS_LOOP_HZ", loop_hz)
        self.loop_hz = int(reg["SYS_LOOP_HZ"])
        self.frame_dt = 1.0 / self.loop_hz
        self.plant = Plant(airframe, seed=seed, noise=noise, ideal_voltage=ideal_voltage, wind=wind,
                           physics_hz=max(physics_hz, self.loop_hz))
        self.fw = Firmware(reg, timer=timer)
        self.truth = truth
        self.sensor_enabled = True
        self.messages: list[tuple[float, int, str]] = []
        self._sensor = SensorFrame()

    @property
    def t(self) -> float:
        """Simulated time (s)."""
        return self.plant.time_us * 1e-6

    def step(self) -> None:
        pl, fw = self.plant, self.fw
        sensor = self._sensor
        sensor.fill(pl.hil_sensor_fields())
        if pl.due:
            for m in pl.due_messages(esc=False):  # the firmware reads no ESC telemetry (RAW_RPM)
                fw.handle_sim_message(m)
        if self.truth:
            fw.handle_sim_message(pl.hil_state_quaternion())
        if self.sensor_enabled:
            out = fw.tick(sensor)
        else:
            out = fw.tick_stale(pl.time_us)
        pl.set_commands(out.controls)
        pl.advance(self.frame_dt)
        if fw.messages:
            for sev, text in fw.drain_messages():
                self.messages.append((self.t, sev, text))

    def run_for(self, seconds: float, each: Callable[["InProcessSim"], None] | None = None) -> None:
        n = int(round(seconds * self.loop_hz))
        for _ in range(n):
            if each is not None:
                each(self)
            self.step()

    def run_until(self, cond: Callable[["InProcessSim"], bool], timeout_s: float) -> bool:
        n = int(round(timeout_s * self.loop_hz))
        for _ in range(n):
            if cond(self):
                return True
            self.step()
        return cond(self)

    def wait_ready(self, timeout_s: float = 10.0) -> bool:
        """Run until the estimator has converged (pre-arm ready)."""
        e = self.fw.est.status
        return self.run_until(lambda s: e.attitude_converged and e.alt_converged and self.fw.batt.status.valid,
                              timeout_s)

    def texts(self) -> list[str]:
        return [t for _, _, t in self.messages]

    def takeoff(self, alt_m: float, timeout_s: float = 10.0) -> None:
        """Arm and take off (raises with the firmware's reason on refusal)."""
        if not self.wait_ready(timeout_s):
            raise RuntimeError("estimator not ready")
        ok, why = self.fw.arm()
        if not ok:
            raise RuntimeError(why)
        ok, why = self.fw.takeoff(alt_m)
        if not ok:
            raise RuntimeError(why)

    @property
    def altitude_m(self) -> float:
        return self.plant.altitude_m

    def finite(self) -> bool:
        return all(math.isfinite(v) for v in self.plant.state) and all(math.isfinite(v) for v in self.fw.motor)
