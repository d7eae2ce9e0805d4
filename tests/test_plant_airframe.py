"""Airframe parameters and TOML loading."""
import pytest

from plant.airframe import Airframe, AirframeError, load_airframe


def test_defaults_are_airframe_md():
    af = Airframe()
    assert af.body.ixx == pytest.approx(0.0034743, rel=1e-4)
    assert af.body.izz == pytest.approx(0.0069486, rel=1e-4)
    assert af.body.arm_a_m == pytest.approx(0.11844, rel=1e-4)
    assert af.motor.kt_nm_per_a == pytest.approx(0.006821, rel=1e-3)


def test_toml_overrides_and_derives_inertia(tmp_path):
    f = tmp_path / "heavy.toml"
    f.write_text("[body]\nmass_kg = 1.0\n[battery]\ncapacity_ah = 5\n")
    af = load_airframe(f)
    assert af.body.mass_kg == 1.0 and af.battery.capacity_ah == 5.0
    assert af.body.ixx == pytest.approx(1.0 / 3 * (0.335 / 2 ** 0.5 / 2) ** 2)


@pytest.mark.parametrize("text,needle", [
    ("[body]\nmas_kg = 1.0\n", "mas_kg"),
    ("[body]\nmass_kg = 'heavy'\n", "mass_kg"),
    ("[bodyy]\nmass_kg = 1.0\n", "bodyy"),
    ("[motor]\nkt_mode = 'other'\n", "kt_mode"),
    ("[body\nmass_kg = 1\n", "line"),
])
def test_bad_toml_names_the_key_or_line(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(AirframeError) as e:
        load_airframe(f)
    assert needle in str(e.value) and "bad.toml" in str(e.value)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(AirframeError, match="cannot read"):
        load_airframe(tmp_path / "none.toml")


def test_shipped_reference_toml_equals_defaults():
    from pathlib import Path
    import plant
    af = load_airframe(Path(plant.__file__).parent / "airframes" / "reference.toml")
    assert af == Airframe()
