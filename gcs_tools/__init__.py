"""quad-sitl ground side: the ``quad-sitl`` command, the in-process closed loop, the MAVLink
client, scenarios and the Rerun recorder.  May import both ``plant`` and ``fc_firmware``."""
