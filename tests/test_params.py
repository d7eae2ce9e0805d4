"""fc_firmware.params: the registry, and each block's params dataclass built from its ParamDef table
(every default written once, in the table)."""
from __future__ import annotations

import dataclasses
import math

import pytest

from fc_firmware import battery_monitor, estimator
from fc_firmware.control import altitude, attitude, mixer, position, rate
from fc_firmware.params import (
    ParamDef,
    ParamError,
    ParamFields,
    ParamRegistry,
    RegistryParams,
)

BLOCKS = [
    (rate.RateParams, rate.PARAMS),
    (attitude.AttitudeParams, attitude.PARAMS),
    (altitude.AltitudeParams, altitude.PARAMS),
    (position.PositionParams, position.PARAMS),
    (mixer.MixerParams, mixer.PARAMS),
    (estimator.EstimatorParams, estimator.PARAMS),
    (battery_monitor.BatteryParams, battery_monitor.PARAMS),
]
IDS = [cls.__name__ for cls, _ in BLOCKS]


class Recorder(dict):
    """A registry stand-in that records which names are read."""

    def __init__(self, defs):
        super().__init__((d.name, float(d.default)) for d in defs)
        self.read: set[str] = set()

    def __getitem__(self, name):
        self.read.add(name)
        return super().__getitem__(name)


@pytest.mark.parametrize("cls, table", BLOCKS, ids=IDS)
def test_block_defaults_are_the_table_defaults_as_a_fresh_registry_gives_them(cls, table):
    assert cls() == cls.from_registry(ParamRegistry(table))


@pytest.mark.parametrize("cls, table", BLOCKS, ids=IDS)
def test_every_table_parameter_feeds_a_field_and_no_other_is_read(cls, table):
    rec = Recorder(table)
    cls.from_registry(rec)
    assert rec.read == {d.name for d in table}


@pytest.mark.parametrize("cls, table", BLOCKS, ids=IDS)
def test_every_field_is_declared_against_the_table(cls, table):
    assert issubclass(cls, RegistryParams)
    for f in dataclasses.fields(cls):
        assert "read" in f.metadata, f.name


@pytest.mark.parametrize("cls, table", BLOCKS, ids=IDS)
def test_table_names_fit_the_mavlink_16_characters(cls, table):
    assert all(1 <= len(d.name) <= 16 for d in table)


def test_a_name_over_16_characters_is_refused():
    with pytest.raises(ParamError):
        ParamDef("BAT_SEVENTEEN_CHR", 1.0, 0.0, 2.0, "", "too long")


def test_changed_values_arrive_converted():
    reg = ParamRegistry(rate.PARAMS + altitude.PARAMS + mixer.PARAMS)
    reg.update({"RATE_MAX_Y": 90.0, "RATE_RLL_P": 0.05, "ALT_MODE": 1, "MC_AIRMODE": 1})
    r = rate.RateParams.from_registry(reg)
    assert r.max_y == math.radians(90.0) and r.roll.p == 0.05 and r.pitch.p == 0.04
    a = altitude.AltitudeParams.from_registry(reg)
    assert a.mode == 1 and isinstance(a.mode, int)
    assert (a.single.out_min, a.single.out_max, a.single.d_on_meas) == (-1e6, 1e6, False)
    assert mixer.MixerParams.from_registry(reg).airmode is True


def test_blocks_stay_buildable_standalone_with_overrides():
    p = rate.RateParams(ff_roll=0.05)
    assert p.ff_roll == 0.05 and p.roll == rate.RateParams().roll


def test_a_field_for_a_name_outside_its_table_is_refused():
    fields = ParamFields((ParamDef("X_GAIN", 1.0, 0.0, 2.0, "", "a gain"),))
    with pytest.raises(ParamError):
        fields("Y_GAIN")


def test_registry_keeps_registration_order_and_accepts_identical_redeclaration():
    reg = ParamRegistry(rate.PARAMS)
    reg.add(attitude.PARAMS)
    names = reg.names()
    assert names[:len(rate.PARAMS)] == [d.name for d in rate.PARAMS]
    assert names.count("RATE_MAX_RP") == 1
    with pytest.raises(ParamError):
        reg.add((ParamDef("ATT_RLL_P", 5.0, 0.0, 30.0, "1/s", "other default"),))
