"""PX4 custom_mode encoding round trip and name lookup."""
import pytest

from fc_firmware.modes import Mode, mode_from_name, mode_from_px4, px4_custom_mode


@pytest.mark.parametrize("mode", list(Mode))
def test_custom_mode_round_trip(mode):
    assert mode_from_px4(px4_custom_mode(mode)) == mode


def test_px4_values():
    assert px4_custom_mode(Mode.OFFBOARD) == 6 << 16
    assert px4_custom_mode(Mode.AUTO_LAND) == (4 << 16) | (6 << 24)
    # navigation.md's table: the custom_mode values clients send
    for mode, cm in ((Mode.POSCTL, 196608), (Mode.POSCTL_ORBIT, 16973824), (Mode.AUTO_LOITER, 50593792),
                     (Mode.AUTO_MISSION, 67371008), (Mode.AUTO_RTL, 84148224), (Mode.AUTO_LAND, 100925440),
                     (Mode.OFFBOARD, 393216)):
        assert px4_custom_mode(mode) == cm
        assert mode_from_px4(cm) == mode
    assert mode_from_px4((4 << 16) | (7 << 24)) is None  # AUTO.FOLLOW_TARGET is not provided


def test_names():
    assert mode_from_name("auto.land") == Mode.AUTO_LAND
    assert mode_from_name("hold") == Mode.AUTO_LOITER
    assert mode_from_name("nonsense") is None
