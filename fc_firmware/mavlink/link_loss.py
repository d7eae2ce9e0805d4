"""GCS and RC link loss, timed on the ground links (part of the process shell).

Both are timed as the OFFBOARD setpoint loss is: in wall seconds during which the simulated clock
ran (``Services.on_wall`` adds a wall step only if a firmware tick happened in it), so a held
clock or a slow machine never raises a false alarm, and ground senders pacing themselves on the
wall clock (HEARTBEAT at 1 Hz) are never late at any --speed, max-speed lockstep included.

* GCS: a HEARTBEAT of type MAV_TYPE_GCS from any peer of any ground link.  Lost after
  COM_DL_LOSS_T s without one, but only once one was seen since power-on: as PX4 (Commander's
  data-link check times from the last GCS heartbeat and never from boot), a vehicle that no
  ground station ever talked to has no link to lose.  (PX4 also refuses to arm without a GCS when
  NAV_DLL_ACT > 0; this firmware does not.)
* RC: an accepted MANUAL_CONTROL.  Lost after COM_RC_LOSS_T s without one, once sticks were seen.

While lost, ``Firmware.gcs_link_lost()`` / ``rc_link_lost()`` are called on every wall pass (the
failsafe says it once and acts when the vehicle is in a state to act on it); the first message
back calls them with ``lost=False``.
"""
from __future__ import annotations

from simlink import mavlink


class LinkLossWatch:
    """Mixin of :class:`fc_firmware.mavlink.services.Services`: the GCS and RC link watchdogs."""

    def _link_loss_init(self) -> None:
        self.gcs_heard = False  # a GCS HEARTBEAT was seen since power-on
        self.gcs_run_s = 0.0  # wall s the clock ran since the last GCS HEARTBEAT
        self.gcs_down = False
        self.rc_heard = False  # an accepted MANUAL_CONTROL was seen since power-on
        self.rc_run_s = 0.0  # wall s the clock ran since the last one
        self.rc_down = False
        self._heard_now = [False, False]  # (GCS, RC) heard in this pass: its wall step came before

    def _heartbeat_in(self, link, addr, msg, now) -> None:
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        self.gcs_heard = True
        self.gcs_run_s = 0.0
        self._heard_now[0] = True
        if self.gcs_down:
            self.gcs_down = False
            self.log(f"fc: GCS HEARTBEAT again from {addr[0]}:{addr[1]} on {link.name}")
            self.fw.gcs_link_lost(False)
            self._flush_fw_messages()

    def _sticks_in(self) -> None:
        """An accepted MANUAL_CONTROL."""
        self.rc_heard = True
        self.rc_run_s = 0.0
        self._heard_now[1] = True
        if self.rc_down:
            self.rc_down = False
            self.log("fc: MANUAL_CONTROL again")
            self.fw.rc_link_lost(False)
            self._flush_fw_messages()

    def _watch_links(self, dt_wall: float, ran: bool) -> None:
        """Every wall pass (dt_wall s since the last; ``ran``: the simulated clock ran in it):
        count the silence, declare a link lost, and keep the firmware told while it is.  A
        message heard in this pass came at its end: the pass's step is not silence."""
        fw = self.fw
        heard = self._heard_now
        if ran:
            if not heard[0]:
                self.gcs_run_s += dt_wall
            if not heard[1]:
                self.rc_run_s += dt_wall
        heard[0] = heard[1] = False
        said = False
        if self.gcs_heard and self.gcs_run_s > fw.params["COM_DL_LOSS_T"]:
            if not self.gcs_down:
                self.gcs_down = True
                self.log(f"fc: no GCS HEARTBEAT for {self.gcs_run_s:.1f} s (wall, clock running)")
            fw.gcs_link_lost()
            said = True
        if self.rc_heard and self.rc_run_s > fw.params["COM_RC_LOSS_T"]:
            if not self.rc_down:
                self.rc_down = True
                self.log(f"fc: no MANUAL_CONTROL for {self.rc_run_s:.1f} s (wall, clock running)")
            fw.rc_link_lost()
            said = True
        if said and fw.messages:
            self._flush_fw_messages()
