"""The reference figures of airframe.md, and `quad-sitl trim --json`."""
import json
import subprocess
import sys

import pytest

from plant.airframe import Airframe, MotorParams
from plant.trim import hover_trim, linearise

REL = 0.005


@pytest.fixture(scope="module")
def trim():
    return hover_trim(Airframe(), 11.4)


@pytest.mark.parametrize("field,expected", [
    ("full_throttle_rpm", 11970), ("full_throttle_thrust_n", 8.53), ("thrust_to_weight", 4.68),
    ("hover_rpm", 5547), ("hover_thrust_n", 1.822), ("hover_torque_nm", 0.02372),
    ("hover_motor_voltage_v", 4.094), ("hover_command", 0.359), ("hover_current_a", 13.9),
    ("hover_current_report_kt_a", 132.8),
])
def test_reference_figure_within_half_percent(trim, field, expected):
    assert getattr(trim, field) == pytest.approx(expected, rel=REL)


def test_report_kt_mode_gives_report_current():
    af = Airframe(motor=MotorParams(kt_mode="report"))
    t = hover_trim(af, 11.4)
    assert t.hover_current_a == pytest.approx(132.8, rel=REL)


def test_linear_model_structure():
    d = linearise()
    names = d["state_names"]
    A = d["A"]
    ix = names.index
    # double integrators: x, y and yaw
    assert A[ix("x")][ix("vx")] == 1.0 and A[ix("yaw")][ix("r")] == pytest.approx(1.0)
    # roll/pitch driven through the motors (rpm states), not directly by the inputs
    assert d["B"][ix("p")] == [0.0, 0.0, 0.0, 0.0]
    assert abs(A[ix("p")][ix("rpm3")]) > 0
    # tilt couples to horizontal acceleration with g
    assert A[ix("vx")][ix("pitch")] == pytest.approx(-9.81, rel=1e-6)
    assert A[ix("vy")][ix("roll")] == pytest.approx(9.81, rel=1e-6)
    eig = d["eigenvalues"]
    lag = [e for e in eig if e[0] < -1.0]
    assert len(lag) == 4 and all(e[0] == pytest.approx(-1 / 0.030, rel=1e-6) for e in lag)
    assert sum(1 for e in eig if abs(e[0]) < 1e-6 and abs(e[1]) < 1e-6) == 12


def test_trim_json_cli_matches_table():
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "trim", "--json"],
                         capture_output=True, text=True, check=True).stdout
    d = json.loads(out)
    for key in ("hover_rpm", "hover_command", "hover_motor_voltage_v", "hover_current_a",
                "thrust_to_weight", "A", "B", "eigenvalues", "state_names", "input_names"):
        assert key in d
    assert d["hover_rpm"] == pytest.approx(5547, rel=REL)
    assert d["hover_command"] == pytest.approx(0.359, rel=REL)
    assert d["hover_current_a"] == pytest.approx(13.9, rel=REL)
    assert d["thrust_to_weight"] == pytest.approx(4.68, rel=REL)
    assert len(d["A"]) == 16 and len(d["B"][0]) == 4
    assert all(len(e) == 2 for e in d["eigenvalues"])


def test_trim_cli_readable_output():
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "trim"],
                         capture_output=True, text=True, check=True).stdout
    assert "hover RPM" in out and "Eigenvalues" in out and "5547" in out
