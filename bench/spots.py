"""Spot mode on the MPDS driver through a real serial exchange (a pty served by the simulated
driver, in real time): how long a tick's spot set takes to reach the wire, against one
homogeneous set_rf + status read measured in the same run.

    python bench/spots.py [--spots 10] [--repeats 40] [--reply none|empty|echo]
                          [--out bench/results/spots.json]

For N spots the Illumination sends a cycle of N + 1 slots (the park first, where the cycle is
confirmed, then the spots). Measured, each ``--repeats`` times, interleaved:

* ``apply``: from ``set_spots`` being called to the first full cycle of hops sent (every
  slot's ``L1F`` + ``L2F`` written), with zero dwells but the park's, which holds the
  confirmation read (``confirm_s``), so only the exchange counts; and
  ``confirm``: the one ``q`` + ``S`` read that confirms it, made right after ``set_spots``
  returns (in the park slot, as the loop's check makes it). Two schedules: the hops paced at
  the MPDS's 57600 baud (``hop_s`` = 3.83 ms, what a real line takes: a pty has no baud
  rate), and unpaced (the software's own cost). ``first``: RF was off (the beam is first put
  at the first spot and RF switched on, both confirmed); ``next``: RF already on (every tick
  after the first).
* ``homogeneous``: ``set_rf(True)`` (``L1O1`` ``L2O1`` ``S``) and one ``status`` read.
* ``tick``: what the loop itself waits for in a tick, through the Illumination, with the laser
  on a pty too: a spot tick (``set_spots`` of the N targets at 0.3-0.66 W/mm², moved a little
  each repeat, then ``check()``: the laser's ``l?`` and the cycle's confirmation) against a
  homogeneous tick (``set_intensity_w_mm2`` then ``check()``: ``p``, ``l?``, ``q``, ``S``),
  interleaved, each the second of two in its mode (the steady state: RF already on), the hops
  paced at 57600 baud. The loop waits for this; the hops themselves go on in the thread.
* ``cycle``: the default plan's cycle (0.25 s) for the N spots at 0.3-0.66 W/mm², run for
  2 s: the period between the driver's receipts of the first slot, against the plan.

The wire times at 57600 baud of the same bytes are printed beside (computed, 10 bits a byte).
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import statistics
import time
from pathlib import Path

from navctl.hardware.aod import STATUS_LATENCY_S, MPDSDeflector, MPDSScanner, wire_time_s
from navctl.hardware.illumination import (
    Illumination,
    OpticalCalibration,
    SpotMode,
    SpotOptics,
    SpotTarget,
    plan_spots,
)
from navctl.hardware.laser import CoboltLaser
from navctl.hardware.serial_port import SerialSettings, open_port
from navctl.sim_camera.devices import PtyServer, SimCobolt, SimMPDS
from navctl.sim_camera.spots import SimAOD

ROOT = Path(__file__).resolve().parent.parent
BAUD = 57600
GOAL_MS = 50.0


def stats(values: list[float]) -> dict[str, float]:
    ms = sorted(v * 1e3 for v in values)
    return {"median_ms": statistics.median(ms), "p90_ms": ms[int(0.9 * (len(ms) - 1))],
            "max_ms": ms[-1]}


def spot_set(n: int, k: int) -> list[tuple[float, float]]:
    """n + 1 slots (the park first), moved a little every repeat, as particles move."""
    return [(78.5, 81.0)] + [(82.0 + 2.0 * i + 0.01 * k, 84.0 + 1.5 * i) for i in range(n)]


def main() -> int:
    parser = argparse.ArgumentParser(description="Spot mode on a pty MPDS: a spot set's "
                                     "exchange against a homogeneous set_rf + status read.")
    parser.add_argument("--spots", type=int, default=10, help="spots a set (default 10)")
    parser.add_argument("--repeats", type=int, default=40, help="repeats (default 40)")
    parser.add_argument("--reply", choices=["none", "empty", "echo"], default="none",
                        help="the simulated firmware's answer to a setting")
    parser.add_argument("--baud", type=int, default=BAUD,
                        help="the line the paced schedule stands for (default 57600, the "
                        "MPDS's)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "spots.json")
    args = parser.parse_args()
    device = SimMPDS(sim_reply=args.reply)
    server = PtyServer(device)
    servers = [server]
    port = open_port(SerialSettings(url=server.path, baudrate=BAUD, timeout_s=0.5,
                                    write_timeout_s=0.5))
    aod = MPDSDeflector(port)
    n = args.spots
    rows: dict[str, list[float]] = {}
    try:
        for _ in range(3):  # warm: the first exchanges of a pty are slower
            aod.set_rf(True)
            aod.status()
            aod.set_rf(False)
        for k in range(args.repeats):
            for paced in (True, False):
                name = f"paced at {args.baud} baud" if paced else "unpaced"
                scanner = MPDSScanner(aod, baudrate=args.baud if paced else 10**9)
                for when in ("first", "next"):
                    spots = spot_set(n, k)
                    dwell = [scanner.confirm_s] + [0.0] * n  # the park holds the read
                    began = time.monotonic()
                    scanner.set_spots(spots, dwell)
                    returned = time.monotonic()
                    scanner.confirm()
                    confirmed = time.monotonic()
                    if not scanner.wait_first_cycle(5.0):
                        raise RuntimeError("the first cycle was never sent")
                    sent = scanner.first_cycle_at_s
                    for key, value in ((f"{name}, {when}: apply", sent - began),
                                       (f"{name}, {when}: confirm", confirmed - returned),
                                       (f"{name}, {when}: set_spots returns", returned - began),
                                       (f"{name}, {when}: applied and confirmed",
                                        max(sent, confirmed) - began)):
                        rows.setdefault(key, []).append(value)
                scanner.stop()
            began = time.monotonic()
            aod.set_rf(True)
            aod.status()
            rows.setdefault("homogeneous: set_rf(True) + status", []).append(
                time.monotonic() - began)
            aod.set_rf(False)
        # the loop's tick, through the Illumination, the laser on a pty too
        laser_server = PtyServer(SimCobolt())
        servers.append(laser_server)
        laser = CoboltLaser(open_port(SerialSettings(url=laser_server.path, timeout_s=0.5,
                                                     write_timeout_s=0.5)), max_power_w=0.25)
        light = Illumination(laser, aod, OpticalCalibration(), max_intensity_w_mm2=0.68)
        scanner = MPDSScanner(aod, baudrate=args.baud)
        light.enable_spots(SpotMode(scanner, SimAOD().calibration()))
        light.arm()
        for k in range(args.repeats):  # each mode's second tick: the steady state
            for tick in range(2):
                targets = [SpotTarget(300.0 + 60 * i + 0.3 * (2 * k + tick), 400.0 + 20 * i,
                                      0.3 + 0.04 * i + 0.001 * tick) for i in range(n)]
                began = time.monotonic()
                light.set_spots(targets)
                light.check()
                if tick:
                    rows.setdefault("tick, spots: set_spots + check", []).append(
                        time.monotonic() - began)
            for tick in range(2):
                began = time.monotonic()
                light.set_intensity_w_mm2(0.3 + 0.001 * (2 * k + tick))
                light.check()
                if tick:
                    rows.setdefault("tick, homogeneous: set_intensity + check", []).append(
                        time.monotonic() - began)
        light.safe_off()
        laser.close()
        # the default plan's cycle, 2 s
        plan = plan_spots([0.3 + 0.04 * i for i in range(n)], max_peak_w_mm2=1e4,
                          hop_s=MPDSScanner(aod).hop_s, cycle_s=SpotOptics().cycle_s,
                          confirm_s=MPDSScanner(aod).confirm_s,
                          peak_step_w_mm2=SpotOptics().peak_w_mm2(1e-4, 0.5))
        scanner = MPDSScanner(aod)
        spots = spot_set(n, 0)
        since = len(device.commands)
        scanner.set_spots(spots, [plan.park_s, *plan.dwell_s])
        time.sleep(2.0)
        scanner.stop()
        firsts = [t for t, c in device.commands[since:] if c == f"L1F{spots[0][0]:.3f}"][1:]
        periods = [b - a for a, b in itertools.pairwise(firsts)]
    finally:
        aod.close()
        for each in servers:
            each.stop()
    paced = MPDSScanner(aod, baudrate=args.baud)
    status_line = len("l1 F=95.000 P=18.00 ON") + 2
    wire = {"hops of a set (access time included)": (n + 1) * paced.hop_s,
            "confirmation (q + S and their replies)": paced.confirm_s - STATUS_LATENCY_S,
            "homogeneous (L1O1 L2O1 S and 2 lines; S and 2 lines)": wire_time_s(
                5 + 5 + 2 + 2 * status_line + 2 + 2 * status_line, args.baud)}
    print(f"spot set of {n} spots (+ the park: {n + 1} hops), pty MPDS ({args.reply}), "
          f"{args.repeats} repeats; goal: applied and confirmed <= {GOAL_MS:g} ms")
    print(f"{'measured':58} {'median ms':>9} {'p90 ms':>7} {'max ms':>7}")
    table = {}
    for key, values in rows.items():
        table[key] = stats(values)
        s = table[key]
        print(f"{key:58} {s['median_ms']:9.2f} {s['p90_ms']:7.2f} {s['max_ms']:7.2f}")
    base = table["homogeneous: set_rf(True) + status"]["median_ms"]
    for key in (f"paced at {args.baud} baud, next: applied and confirmed",
                "unpaced, next: applied and confirmed"):
        print(f"{key}: {table[key]['median_ms'] / base:.1f}x the homogeneous exchange")
    tick = table["tick, spots: set_spots + check"]["median_ms"] / table[
        "tick, homogeneous: set_intensity + check"]["median_ms"]
    print(f"the loop's tick in spot mode: {tick:.2f}x the homogeneous tick's (medians)")
    print(f"{f'on the wire at {args.baud} baud (computed)':58}")
    for key, value in wire.items():
        print(f"  {key:56} {value * 1e3:9.2f}")
    cycle = {"planned_s": plan.cycle_s, "measured_mean_s": statistics.fmean(periods),
             "measured_sd_s": statistics.pstdev(periods), "cycles": len(periods),
             "scale": plan.scale, "peak_w_mm2": plan.peak_w_mm2, "park_s": plan.park_s}
    print(f"default plan's cycle: planned {plan.cycle_s * 1e3:.1f} ms, measured "
          f"{cycle['measured_mean_s'] * 1e3:.2f} ± {cycle['measured_sd_s'] * 1e3:.2f} ms (SD, "
          f"{len(periods)} cycles); peak {plan.peak_w_mm2:.2f} W/mm², scale {plan.scale:g}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "benchmark": "spots", "spots": n, "repeats": args.repeats, "reply": args.reply,
        "goal_ms": GOAL_MS, "baud": args.baud, "measured": table, "wire_s": wire, "cycle": cycle,
        "machine": platform.platform(), "python": platform.python_version()}, indent=2))
    print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
