"""``quad-sitl up --count N --rerun FILE.rrd``: the whole fleet in one recording, each vehicle
under ``/vehicles/{sysid}``, placed in the first one's frame; the .rrd read back with rerun's
RrdReader."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import rerun.chunk as rc

from gcs_tools.client import free_udp_ports

ROOT = Path(__file__).resolve().parents[1]


def test_up_count_rerun_records_every_vehicle_under_its_system_id(tmp_path):
    n, sim_s = 2, 3.0
    ports = free_udp_ports(3 * n + 1)
    gcs, sim, fc_gcs, fc_api = ports[0], ports[1:1 + n], ports[1 + n:1 + 2 * n], ports[1 + 2 * n:]
    rrd = tmp_path / "fleet.rrd"
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(ROOT))
    args = [sys.executable, "-m", "gcs_tools.cli", "up", "--count", str(n), "--speed", "max", "--duration", str(sim_s),
            "--rerun", str(rrd), "--gcs", f"127.0.0.1:{gcs}", "--sim-port", ",".join(map(str, sim)),
            "--gcs-port", ",".join(map(str, fc_gcs)), "--api-port", ",".join(map(str, fc_api)),
            "--state-dir", str(tmp_path / "state"), "--wipe"]
    (tmp_path / "state").mkdir()
    r = subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "recorder pid" in r.stderr and r.stderr.count("lost 0 ") == n, r.stderr[-3000:]
    rows: dict[str, int] = {}
    offsets = {}
    for ch in rc.RrdReader(str(rrd)).stream():
        e = str(ch.entity_path)
        rows[e] = rows.get(e, 0) + ch.num_rows
        b = ch.to_record_batch()
        if e.endswith("/world") and "Transform3D:translation" in b.schema.names:
            offsets[e] = b.column("Transform3D:translation").to_pylist()[0][0]
    for s in (1, 2):
        for e in ("altitude/true", "attitude/roll/estimate", "world/vehicle", "motors/1/command"):
            k = f"/vehicles/{s}/{e}"
            assert abs(rows.get(k, 0) - 50 * sim_s) <= 3, (k, rows.get(k), sorted(rows)[:40])
        assert rows.get(f"/vehicles/{s}/events", 0) >= 1
    assert not [e for e in rows if e.startswith(("/altitude", "/attitude", "/world"))]  # nothing outside /vehicles
    assert offsets["/vehicles/1/world"] == pytest.approx([0.0, 0.0, 0.0], abs=0.02)
    assert offsets["/vehicles/2/world"] == pytest.approx([0.0, 5.0, 0.0], abs=0.02)
