"""Spot mode for the fault and signal tests: a ``prepare`` for a run that puts its light in
spot mode. Until the loop drives spot sets itself (one per tick for many particles, a later
change), this stands in for it: the loop's one intensity a tick becomes a spot set of one
spot at the particle, through :meth:`Illumination.set_spots`, and everything else (the
once-a-tick check, blanking, the safe-off, the teardown) is the loop's and the rig's own.

What the instruments received is judged by its order (indices into the simulated driver's
command log), never by when it arrived."""

from __future__ import annotations

import re
from typing import Any

from navctl.hardware.illumination import SpotOptics, SpotTarget
from navctl.sim_camera.devices import SimMPDS
from navctl.sim_camera.spots import SimAOD

MODES = ["homogeneous", "spot"]
#: the simulated driver's frequencies at power-up: what the safe-off puts back
CENTRE = "95.000"


def spot_mode_of(optics: SpotOptics | None = None) -> Any:
    """A ``prepare(loop, rig)``: spot mode on the open rig, one spot on the particle."""

    def prepare(loop: Any, rig: Any) -> None:
        rig.spot_mode(SimAOD().calibration(), optics)
        light = rig.illumination

        def as_spot(intensity_w_mm2: float) -> float:
            x, y = rig.sim.position_px
            light.set_spots([SpotTarget(x, y, intensity_w_mm2)])
            return float(light.intensity_w_mm2)

        light.set_intensity_w_mm2 = as_spot

    return prepare


spot_mode = spot_mode_of()


def prepare_for(mode: str) -> Any:
    return spot_mode if mode == "spot" else None


def hops(aod: SimMPDS) -> list[int]:
    """The positions in the driver's command log of each hop's first command (``L1F...``)."""
    return [i for i, (_, c) in enumerate(aod.commands) if re.fullmatch(r"L1F[0-9.]+", c)]


def last_rf_off(aod: SimMPDS) -> int:
    """The position in the driver's command log of the last RF off (``L1O0``)."""
    return max(i for i, (_, c) in enumerate(aod.commands) if c == "L1O0")


def moved_after_the_light_went_off(aod: SimMPDS) -> list[str]:
    """The frequency settings the driver received after the RF off that followed its last
    RF on, other than those putting a channel back at its power-up frequency (the
    safe-off's restore): a hop there would be the cycle still running after the safe-off.
    Empty when the light never went on."""
    commands = [c for _, c in aod.commands]
    ons = [i for i, c in enumerate(commands) if c == "L1O1"]
    if not ons:
        return []
    off = next((i for i in range(ons[-1], len(commands)) if commands[i] == "L1O0"), None)
    assert off is not None, "RF was never switched off after it was last switched on"
    return [c for c in commands[off:]
            if re.fullmatch(r"L\dF[0-9.]+", c) and c[3:] != CENTRE]
