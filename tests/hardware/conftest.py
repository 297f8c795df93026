"""Laser and AOD drivers on every transport: the in-process simulated port (virtual time) and a
real serial port (a pty served by the simulated device, real time)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from navctl.hardware.serial_port import SerialSettings, open_port
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.devices import LineDevice, PtyServer, SimSerial

TIMEOUT_S = 0.2  # short, so that timeout faults are quick over the pty too


@dataclass
class Link:
    """A device, a port to it, and the clock that port's timeouts run on."""

    kind: str
    device: LineDevice
    port: Any
    clock: Any
    url: str | None = None

    def elapsed(self, since: float) -> float:
        return self.clock() - since


@pytest.fixture(params=["sim", "pty"])
def link_factory(request) -> Iterator[Any]:
    servers: list[PtyServer] = []
    ports: list[Any] = []

    def make(device_cls: type[LineDevice], **kwargs: Any) -> Link:
        if request.param == "sim":
            clock = VirtualClock()
            device = device_cls(clock, **kwargs)
            port = SimSerial(device, clock, clock.sleep, TIMEOUT_S, TIMEOUT_S)
            return Link("sim", device, port, clock)
        import time

        device = device_cls(time.monotonic, **kwargs)
        server = PtyServer(device)
        servers.append(server)
        port = open_port(SerialSettings(url=server.path, timeout_s=TIMEOUT_S,
                                        write_timeout_s=TIMEOUT_S))
        ports.append(port)
        return Link("pty", device, port, time.monotonic, server.path)

    yield make
    for port in ports:
        if port.is_open:
            port.close()
    for server in servers:
        server.stop()
