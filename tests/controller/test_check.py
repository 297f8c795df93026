"""``navctl check`` and what every surface says is real: the first day at the rig.

The instruments are navctl's own byte-level simulations on ptys (switched on before each case,
as a lab may find them), so the drivers speak to them through a real serial port.
"""

from __future__ import annotations

import json

import pytest

from navctl.controller.commands.cli import main
from navctl.sim_camera.devices import Fault, PtyServer, SimCobolt, SimMPDS

SMALL = "[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n"


@pytest.fixture
def instruments():
    laser = SimCobolt(sim_serial="LAB-LASER-0042")
    aod = SimMPDS()
    laser.emitting, laser.power_w, aod.rf_on = True, 0.1, {1: True, 2: True}
    servers = [PtyServer(laser), PtyServer(aod)]
    yield laser, aod, servers[0].path, servers[1].path
    for server in servers:
        server.stop()


def checked(capsys, *argv: str) -> tuple[int, dict, list[str]]:
    code = main(["check", *argv, "--json"])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, json.loads(out.strip().splitlines()[-1]), err.splitlines()


def by_role(report: dict) -> dict[str, dict]:
    return {d["role"]: d for d in report["devices"]}


def test_two_real_devices_are_identified_switched_off_and_read_back(capsys, instruments):
    laser, aod, laser_port, aod_port = instruments
    code, report, _ = checked(capsys, "--laser-port", laser_port, "--aod-port", aod_port)
    devices = by_role(report)
    assert code == 0 and report["ok"]
    assert devices["laser"] == devices["laser"] | {
        "real": True, "url": laser_port, "off_confirmed": True, "problem": None,
        "identity": {"serial_number": "LAB-LASER-0042"}}
    assert devices["laser"]["state_before"]["interlock"] == "closed"
    assert devices["aod"]["identity"] == {"product_id": "MPDS2C-SIM"} and devices["aod"]["real"]
    assert set(devices["aod"]["state_before"]["channels"]) == {"1", "2"}
    assert devices["camera"]["real"] is False and devices["camera"]["off_confirmed"] is None
    assert not laser.emitting and not any(aod.rf_on.values())


def test_without_ports_each_device_says_it_is_simulated(capsys):
    code, report, lines = checked(capsys)
    assert code == 0 and all(not d["real"] for d in report["devices"])
    table = "\n".join(lines)
    assert "simulated" in table and "real" not in table.replace("simulated", "")


def test_swapped_ports_are_one_line_each_and_both_end_off(capsys, instruments):
    laser, aod, laser_port, aod_port = instruments
    code, report, lines = checked(capsys, "--laser-port", aod_port, "--aod-port", laser_port)
    assert code == 1 and not report["ok"]
    said = [line for line in lines if line.startswith("navctl: ")]
    assert sum("swapped" in line for line in said) == 2, said
    assert not laser.emitting and not any(aod.rf_on.values())


def test_a_silent_port_is_named_and_the_other_device_still_ends_off(capsys, instruments):
    laser, aod, laser_port, aod_port = instruments
    laser.set_fault(Fault.SILENCE)
    code, report, lines = checked(capsys, "--laser-port", laser_port, "--aod-port", aod_port)
    devices = by_role(report)
    assert code == 1 and "no complete reply" in devices["laser"]["problem"]
    assert devices["laser"]["off_confirmed"] is None and devices["aod"]["off_confirmed"] is True
    assert not any(aod.rf_on.values())
    assert any("no complete reply" in line for line in lines if line.startswith("navctl: "))


def test_a_dry_run_lights_the_particle_at_the_threshold_and_ends_off(capsys):
    code, report, _ = checked(capsys, "--dry-run", "3")
    camera = report["camera"]
    assert code == 0 and camera["frames"] >= 5 and camera["found_fraction"] == 1.0
    assert camera["intensity_w_mm2"] == pytest.approx(0.28) and camera["fps"] > 0
    assert all(d["off_confirmed"] is True for d in report["devices"] if d["role"] != "camera")


def test_a_run_with_real_devices_records_who_they_are(capsys, tmp_path, instruments):
    _laser, _aod, laser_port, aod_port = instruments
    (tmp_path / "rig.toml").write_text(SMALL)
    code = main(["--strategy", "onoff", "--config", "rig.toml", "--laser-port", laser_port,
                 "--aod-port", aod_port, "--period", "0.1", "--max-duration", "1",
                 "--record", "rec", "--json"])
    out, err = capsys.readouterr()
    assert code == 0
    summary = json.loads(out.strip().splitlines()[-1])
    devices = by_role(summary)
    assert devices["laser"]["real"] and devices["laser"]["identity"]["serial_number"] == \
        "LAB-LASER-0042"
    table = {line.split()[0]: line for line in err.splitlines() if line.split()}
    assert f"real: LAB-LASER-0042 on {laser_port}" in table["laser"]
    assert "real:" in table["aod"] and "simulated" in table["camera"]
    assert "none" in table["watchdog"]
    assert err.splitlines()[0].startswith("devices: laser real")  # the status line's first
    run_dir = next((tmp_path / "rec").iterdir())
    header = json.loads((run_dir / "run.json").read_text())
    assert by_role(header)["laser"]["identity"]["serial_number"] == "LAB-LASER-0042"
    log = (run_dir / "navctl.log").read_text()
    assert "laser LAB-LASER-0042 connected" in log and "AOD MPDS2C-SIM connected" in log
