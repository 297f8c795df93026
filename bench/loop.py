"""The closed loop's timing on the simulated rig: per-tick compute and deadline error.

    python bench/loop.py [--ticks 2000] [--realtime-s 120] [--out bench/results/loop.json]

1. Per-tick compute time (everything but waiting for the deadline: grab and render, analysis,
   strategy, serial exchange with the simulated devices, recording), p50 and p99, over
   ``--ticks`` ticks in virtual time, with full-frame recording, beside the same run without
   recording and with ROI recording (the baselines, measured in the same run). Full frames are
   written by the recorder's background thread; its per-frame write time is shown too.
2. Deadline error (when a tick starts minus its deadline, on time.monotonic), p50 and p99,
   over ``--realtime-s`` seconds of real-time ticks at 0.5 s, with full-frame recording.

3. With the live view (``--view-s`` seconds each, real time at 0.1 s, ROI recording): no
   view; the view with one client reading every snapshot; the view with a client that
   connects and never reads. Tick compute p50/p99 and deadline error p50/p99, in one run.

Goals: p99 tick compute <= 2 ms beside the 500 ms period, p99 deadline error <= 1 ms, no
overruns; the view adds at most 0.5 ms to the p99 and causes no overruns.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from navctl.controller.config import load_config  # noqa: E402
from navctl.controller.live.recording import read_steps  # noqa: E402
from navctl.controller.live.session import LiveRun  # noqa: E402


def one_run(frames: str, ticks: int, realtime: bool, root: Path | None) -> dict[str, Any]:
    config = load_config(None, {
        "strategy": {"name": "onoff"}, "seed": 7, "realtime": realtime,
        "target": {"distance_um": 150.0},  # far: the run lasts the whole measurement
        "loop": {"max_duration_s": ticks * 0.5 - 0.25},
        "recording": {"frames": frames}})
    run = LiveRun(config, record_root=root if frames != "none" else None)
    result = run.execute()
    assert run.loop is not None
    writer = run.recorder.writer if run.recorder is not None else None
    compute = np.asarray(run.loop.latencies_ms[1:])  # the first tick loads compiled kernels
    out: dict[str, Any] = {
        "ticks": result.step_count, "outcome": result.outcome.value, "overruns": result.overruns,
        "compute_ms": {"p50": float(np.percentile(compute, 50)),
                       "p99": float(np.percentile(compute, 99)), "max": float(compute.max())},
    }
    if writer is not None and writer.write_s:
        w = np.asarray(writer.write_s) * 1e3
        out["frame_write_ms"] = {"p50": float(np.percentile(w, 50)),
                                 "p99": float(np.percentile(w, 99))}
    if realtime and result.record_dir is not None:
        steps = read_steps(Path(result.record_dir))[1:]
        errors = np.array([s.times["t_start"] - s.times["t_deadline"] for s in steps]) * 1e3
        out["deadline_error_ms"] = {"p50": float(np.percentile(errors, 50)),
                                    "p99": float(np.percentile(errors, 99)),
                                    "max": float(errors.max())}
        stages = {"grab (the simulated camera renders the frame)": ("t_start", "t_grab"),
                  "imaging": ("t_grab", "t_analysis"),
                  "strategy and calibration": ("t_analysis", "t_decision"),
                  "illumination (serial, with read-back)": ("t_decision", "t_actuation")}
        out["stages_ms"] = {}
        for name, (a, b) in stages.items():
            v = np.array([s.times[b] - s.times[a] for s in steps]) * 1e3
            out["stages_ms"][name] = {"p50": float(np.percentile(v, 50)),
                                      "p99": float(np.percentile(v, 99))}
    return out


def view_run(client: str, seconds: float, root: Path) -> dict[str, Any]:
    """A real-time run at 0.1 s with no view, or the view and a ``reading`` or ``stalled``
    client."""
    import http.client
    import socket
    import threading

    from navctl.controller.live.control import LiveControl
    from navctl.controller.view.server import ViewServer

    period = 0.1
    config = load_config(None, {
        "strategy": {"name": "onoff"}, "seed": 7, "realtime": True,
        "target": {"distance_um": 150.0}, "loop": {"max_duration_s": seconds, "period_s": period},
        "recording": {"frames": "roi"}})
    server = None
    reader_stop = threading.Event()
    if client != "none":
        server = ViewServer("127.0.0.1", 0, LiveControl())
        server.start()
        netloc = f"127.0.0.1:{server.port}"
        if client == "reading":
            def read() -> None:
                conn = http.client.HTTPConnection(netloc, timeout=10)
                conn.request("GET", "/api/events", headers={
                    "Host": netloc, "Authorization": f"Bearer {server.token}"})
                response = conn.getresponse()
                while not reader_stop.is_set() and response.readline():
                    pass
                conn.close()

            threading.Thread(target=read, daemon=True).start()
        else:
            stalled = socket.create_connection(("127.0.0.1", server.port))
            stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            stalled.sendall(f"GET /api/events HTTP/1.1\r\nHost: {netloc}\r\nAuthorization: "
                            f"Bearer {server.token}\r\n\r\n".encode())
    run = LiveRun(config, record_root=root, subscribers=[server] if server else [])
    result = run.execute()
    reader_stop.set()
    if server is not None:
        server.stop()
    assert run.loop is not None
    compute = np.asarray(run.loop.latencies_ms[1:])
    steps = read_steps(Path(result.record_dir))[1:]  # type: ignore[arg-type]
    errors = np.array([s.times["t_start"] - s.times["t_deadline"] for s in steps]) * 1e3
    return {"ticks": result.step_count, "overruns": result.overruns,
            "compute_ms": {"p50": float(np.percentile(compute, 50)),
                           "p99": float(np.percentile(compute, 99))},
            "deadline_error_ms": {"p50": float(np.percentile(errors, 50)),
                                  "p99": float(np.percentile(errors, 99))}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--realtime-s", type=float, default=120.0)
    parser.add_argument("--view-s", type=float, default=30.0,
                        help="seconds of each live-view run (0: skip them)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "loop.json")
    args = parser.parse_args()
    results: dict[str, Any] = {}
    views: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        if args.view_s > 0:
            print(f"live-view runs of {args.view_s:g} s each ...", file=sys.stderr, flush=True)
            for client in ("none", "reading", "stalled"):
                views[client] = view_run(client, args.view_s, Path(tmp) / f"view-{client}")
        for frames in ("none", "roi", "full"):
            results[f"virtual, recording {frames}"] = one_run(frames, args.ticks, False,
                                                              Path(tmp) / frames)
        print(f"real-time run of {args.realtime_s:g} s ...", file=sys.stderr, flush=True)
        results["real time, recording full"] = one_run(
            "full", int(args.realtime_s / 0.5) + 1, True, Path(tmp) / "realtime")

    base = results["virtual, recording none"]["compute_ms"]["p50"]
    print(f"{'run':30} {'ticks':>6} {'compute p50':>12} {'p99':>7} {'max':>7} {'x base':>7} "
          f"{'overruns':>8} {'frame write p50/p99':>20} {'deadline err p50/p99':>21}")
    def pair(stats: dict[str, float] | None, digits: int) -> str:
        return f"{stats['p50']:.{digits}f}/{stats['p99']:.{digits}f} ms" if stats else "-"

    for name, r in results.items():
        c = r["compute_ms"]
        print(f"{name:30} {r['ticks']:6d} {c['p50']:10.2f}ms {c['p99']:6.2f} {c['max']:7.2f} "
              f"{c['p50'] / base:7.2f} {r['overruns']:8d} "
              f"{pair(r.get('frame_write_ms'), 2):>20} "
              f"{pair(r.get('deadline_error_ms'), 3):>21}")
    print("real time, per stage (from the recorded monotonic timestamps):")
    for name, v in results["real time, recording full"]["stages_ms"].items():
        print(f"  {name:48} p50 {v['p50']:.3f} ms  p99 {v['p99']:.3f} ms")
    if views:
        base99 = views["none"]["compute_ms"]["p99"]
        print("live view, real time at 0.1 s, ROI recording, same run:")
        for client, r in views.items():
            c, d = r["compute_ms"], r["deadline_error_ms"]
            print(f"  {('no view' if client == 'none' else 'view, ' + client + ' client'):28} "
                  f"ticks {r['ticks']:4d}  compute p50 {c['p50']:.2f} p99 {c['p99']:.2f} ms "
                  f"(p99 {c['p99'] - base99:+.2f} ms)  deadline error p50 {d['p50']:.3f} p99 "
                  f"{d['p99']:.3f} ms  overruns {r['overruns']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "loop", "results": results, "view": views,
                                    "period_s": 0.5}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
