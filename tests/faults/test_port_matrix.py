"""Every combination of the two ports: each device that answered ends off, in its protocol.

{laser port, AOD port} x {the right device, the other instrument, a device that answers
nothing, not given (simulated)}: 16 runs through the command line, each with independent fake
instruments on ptys that start *on* (emitting / RF on). Whatever the combination, every device
that answered is switched off in the protocol it answered and read back, the run prints its
summary and its JSON, and the exit code is 0 for a run that could start and 1 for one that
could not. The run's read-back is confirmed exactly when a laser and an AOD were found and
every port answered.
"""

from __future__ import annotations

import json

import pytest

from navctl.controller.commands.cli import main
from navctl.sim_camera.devices import Fault, PtyServer, SimCobolt, SimMPDS

KINDS = ("right", "other", "silent", "absent")
SMALL = "[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n"


def instrument(role: str, kind: str) -> SimCobolt | SimMPDS | None:
    """The fake instrument on the ``role`` port (laser | aod), switched on."""
    if kind == "absent":
        return None
    laser_kind = (role == "laser") == (kind in ("right", "silent"))
    device: SimCobolt | SimMPDS
    if laser_kind:
        device = SimCobolt()
        device.emitting, device.power_w = True, 0.1
    else:
        device = SimMPDS()
        device.rf_on = {1: True, 2: True}
    if kind == "silent":
        device.set_fault(Fault.SILENCE)
    return device


def is_off(device: SimCobolt | SimMPDS) -> bool:
    if isinstance(device, SimCobolt):
        return not device.emitting
    return not any(device.rf_on.values())


@pytest.mark.parametrize("aod_kind", KINDS)
@pytest.mark.parametrize("laser_kind", KINDS)
def test_every_port_combination_ends_with_every_answering_device_off(capsys, tmp_path,
                                                                     laser_kind, aod_kind):
    (tmp_path / "rig.toml").write_text(SMALL)
    devices = {"laser": instrument("laser", laser_kind), "aod": instrument("aod", aod_kind)}
    servers = {role: PtyServer(d) for role, d in devices.items() if d is not None}
    argv = ["--strategy", "onoff", "--config", "rig.toml", "--period", "0.1",
            "--max-duration", "1", "--json"]
    for role, server in servers.items():
        argv += [f"--{role}-port", server.path]
    try:
        code = main(argv)
    finally:
        for server in servers.values():
            server.stop()
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "internal error" not in err, err
    summary = json.loads(out.strip().splitlines()[-1])  # the JSON, whatever happened
    assert "outcome" in err  # ... and the summary table
    kinds = {"laser": laser_kind, "aod": aod_kind}
    startable = all(k in ("right", "absent") for k in kinds.values())
    assert code == (0 if startable else 1), (code, summary["reason"])
    assert summary["outcome"] in (("timeout", "reached") if startable else ("fault",))
    for role, device in devices.items():
        if device is not None and kinds[role] != "silent":
            assert is_off(device), f"the {type(device).__name__} on the {role} port is left on"
            assert device.commands, "it was never spoken to"
    lasers = [r for r, k in kinds.items() if (r == "laser") == (k in ("right", "absent"))]
    aods = [r for r, k in kinds.items() if (r == "aod") == (k in ("right", "absent"))]
    confirmed = "silent" not in kinds.values() and bool(lasers) and bool(aods)
    assert summary["safe_off"]["confirmed"] is confirmed, summary["safe_off"]
    if kinds["laser"] == "other" or kinds["aod"] == "other":
        assert "swapped" in summary["reason"] or "has the" in " ".join(
            summary["safe_off"]["errors"])
