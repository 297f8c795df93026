"""A run directory: everything needed to replay and reprocess a run.

::

    <root>/run-YYYYMMDD-HHMMSS-<strategy>[-n]/
        run.json        resolved config, calibration, versions, devices, the experiment's
                        metadata, start time; written first (rewritten atomically once the
                        start and the target are known)
        steps.jsonl     one JSON object per tick, flushed to the OS every tick
        frames-000.ome.tif ...   the frames (full, or ROI crops around the particle), up to
                        a thousand a file, as OME-TIFF with the pixel size, each frame's time
                        and each crop's offset (:mod:`navctl.controller.live.frames`); the
                        step says which file and plane hold its frame. Written by a
                        background thread (a full 1280 x 1024 frame takes about 2 ms, which
                        the tick should not wait for).
        navctl.log      every log record from INFO up, tracebacks included
        summary.json    the outcome and the figures of merit, at the end (no absolute paths:
                        ``record_dir`` is the run directory's own name)

Files are written to a temporary name and renamed (``os.replace``), so a crash never leaves a
half-written ``run.json`` or summary; ``steps.jsonl`` is appended and flushed every tick, so a
SIGKILL loses at most the tick in flight (a torn last line is skipped on reading); an OME-TIFF
file counts a frame only once it is written, so every file is whole at every moment. Frames are
written behind the steps: a SIGKILL also loses the frames still queued for the writer, at most
``FRAME_QUEUE`` (8) and usually none or one, always the last ones; their steps remain and
replay counts their frames as missing. Power loss can lose what the OS had not yet written:
``fsync`` is not called every tick, it costs milliseconds. Runs of earlier navctl kept one TIFF
a tick in ``frames/``; every reader reads both.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import platform
import queue
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller.inputs import (
    MAX_STEP_LINE_BYTES,
    MAX_STEP_LINES,
    parse_json,
)
from navctl.controller.live.events import RunInfo, Subscriber
from navctl.controller.live.frames import (
    FORMAT,
    PATTERN,
    PLANES_PER_FILE,
    FrameLayout,
    FrameRef,
    OmeTiffFile,
    RunMetadata,
)
from navctl.controller.live.steps import Step
from navctl.controller.output import json_safe
from navctl.hardware.errors import ConfigError, InputFileError

log = logging.getLogger(__name__)


def dumps(obj: Any) -> str:
    """JSON with NaN/inf as null (a cheap check first: most objects have none)."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(json_safe(obj), separators=(",", ":"))


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("navctl", "numpy", "opencv-python-headless", "pyserial", "pydantic",
                 "tifffile", "numba"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "unknown"
    return out


def folder_label(strategy: str) -> str:
    """The strategy as part of a folder name: ``policy:PATH`` becomes ``policy-STEM``."""
    if strategy.startswith("policy:"):
        strategy = "policy-" + Path(strategy.removeprefix("policy:")).stem
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in strategy) or "run"


def prepare_root(root: Path, flag: str = "--record") -> None:
    """Make the folder ``root`` (to record runs or write results in) or say why it cannot be
    one (ConfigError naming ``flag``): checked before anything is opened or computed."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=root):
            pass
    except FileExistsError:
        raise ConfigError(f"{flag} {str(root)!r}: not a folder (a file of that name "
                          "exists); name a folder") from None
    except OSError as exc:
        raise ConfigError(f"{flag} {str(root)!r}: cannot write there "
                          f"({exc.strerror or exc})") from None


#: Frames that may wait for the writer thread; a SIGKILL loses at most these and the tick in
#: flight (their steps are in steps.jsonl; replay counts their frames as missing). When the
#: disk falls this far behind, the loop waits for it.
FRAME_QUEUE = 8


class _FrameWriter(threading.Thread):
    """Appends queued frames to the run's OME-TIFF files (:mod:`.frames`), each file whole at
    every moment."""

    def __init__(self, folder: Path, run: RunMetadata) -> None:
        super().__init__(name="frame-writer", daemon=True)
        self.folder, self.metadata = folder, run
        self.queue: queue.Queue[tuple[FrameRef, NDArray[Any], float, tuple[int, int]] | None] = \
            queue.Queue(maxsize=FRAME_QUEUE)
        self.write_s: list[float] = []
        self.failed: str | None = None
        self._file: OmeTiffFile | None = None
        self._name: str | None = None
        self.start()

    def run(self) -> None:
        while (item := self.queue.get()) is not None:
            ref, data, delta_t_s, origin = item
            start = time.perf_counter()
            try:
                if ref.file != self._name:
                    self._close_file()
                    self._file = OmeTiffFile(self.folder / ref.file, data.shape, data.dtype,
                                             self.metadata)
                    self._name = ref.file
                assert self._file is not None
                self._file.append(data, delta_t_s, origin)
            except (OSError, ValueError) as exc:  # a full disk must not stop the run
                if self.failed is None:
                    log.error("recording frames failed: %s", exc)
                self.failed = str(exc)
            self.write_s.append(time.perf_counter() - start)
        self._close_file()

    def _close_file(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except (OSError, ValueError) as exc:
                log.error("recording: closing %s failed: %s", self._name, exc)
            self._file, self._name = None, None

    def stop(self, timeout_s: float = 2.0) -> None:
        """Let the queued frames be written, waiting at most ``timeout_s`` (a disk that hangs
        must not hold up the end of a run: the frames still queued are then lost, and said so
        in the log)."""
        with contextlib.suppress(queue.Full):
            self.queue.put(None, timeout=timeout_s)
        self.join(timeout=timeout_s)
        if self.is_alive():
            log.error("recording: %d frame(s) not written within %g s at the end of the run",
                      self.queue.qsize(), timeout_s)


class Recorder(Subscriber):
    """Writes one run directory inside ``root`` (created if needed); a run's critical
    subscriber: if it fails, the run ends as a fault (see :mod:`.events`)."""

    critical = True
    name = "the recording"

    def __init__(self, root: Path, label: str, header: dict[str, Any],
                 frames: str = "roi", roi_size_px: int = 64, folder: str | None = None) -> None:
        root.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        base = folder or f"run-{stamp}-{folder_label(label)}"
        path, n = root / base, 1
        while True:
            try:
                path.mkdir()
                break
            except FileExistsError:
                n += 1
                path = root / f"{base}-{n}"
        self.path = path
        self.frames_mode = frames
        self.roi_size_px = roi_size_px
        started = datetime.now(UTC).isoformat()
        self.header: dict[str, Any] = {"format": "navctl-run/1", "started_utc": started,
                       "versions": versions()} | header
        if frames != "none":
            self.header["frames"] = {"format": FORMAT, "files": PATTERN,
                                     "planes_per_file": PLANES_PER_FILE, "mode": frames}
        write_atomic(path / "run.json", json.dumps(json_safe(self.header), indent=2))
        self._steps = open(path / "steps.jsonl", "a", buffering=1)  # noqa: SIM115
        experiment = self.header.get("experiment") or {}
        self.writer = _FrameWriter(path, RunMetadata(
            path.name, started, float(self.header.get("pixel_size_um", 1.0)),
            {str(k): str(v) for k, v in experiment.items()},
            str(self.header.get("note") or ""))) if frames != "none" else None
        self.layout = FrameLayout()
        self._state = "idle"
        self._centre: tuple[float, float] | None = None
        self._t0_grab: float | None = None

    def update_header(self, **fields: Any) -> None:
        """Add fields to run.json (atomically)."""
        self.header |= fields
        write_atomic(self.path / "run.json", json.dumps(json_safe(self.header), indent=2))

    # -- as a subscriber -----------------------------------------------------------------------

    def on_state(self, state: str, info: RunInfo) -> None:
        """Keep the run's start in run.json: where it began, its targets and legs, the frame
        size, and where the tracker was when the ticks began (replay starts there)."""
        self._state = state
        if info.r0_um is None or not info.waypoints_um:
            return
        start = {"r0_um": list(info.r0_um), "target_um": list(info.waypoints_um[0]),
                 "waypoints_um": [list(w) for w in info.waypoints_um],
                 "frame_shape": list(info.frame_shape or ()),
                 "legs": [dict(leg) for leg in info.legs],
                 "tracker_px": list(info.tracker_start_px)
                 if info.tracker_start_px is not None else None}
        if self.header.get("start") != start:
            self.update_header(start=start)

    def on_step(self, step: Step, image: NDArray[Any] | None) -> None:
        """Write the tick's line (with its frame's origin) and queue its frame. Steps taken
        while the run waits for a target (light off) are not recorded."""
        if self._state == "waiting":
            return
        origin = ref = None
        crop: NDArray[Any] | None = None
        if image is not None:
            origin = self.frame_origin(image.shape, self._centre_of(step))
        if image is not None and origin is not None:
            crop = self.crop(image, origin)
            placed = self.layout.place(crop.shape, crop.dtype)
            ref = (placed.file, placed.plane)
        self.write_step(step.with_origin(origin, ref))
        if crop is not None and origin is not None and ref is not None:
            # last, so the writer thread works while the loop waits for the next deadline
            t_grab = step.times.get("t_grab", step.t_s)
            if self._t0_grab is None:
                self._t0_grab = t_grab
            assert self.writer is not None
            self.writer.queue.put((FrameRef(*ref), crop, t_grab - self._t0_grab, origin))

    def on_end(self, summary: dict[str, Any]) -> None:
        self.close(summary)

    def _centre_of(self, step: Step) -> tuple[float, float] | None:
        """Where an ROI crop is centred: the analysis window (so the crop holds it and replay
        redoes the detection exactly), else the particle, else where it was last."""
        particle = step.particle
        if particle.window is not None:
            x0, y0, x1, y1 = particle.window
            self._centre = ((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2)
        elif particle.x_px is not None and particle.y_px is not None:
            self._centre = (particle.x_px, particle.y_px)
        return self._centre

    # -- the files -----------------------------------------------------------------------------

    def frame_origin(self, shape: tuple[int, ...], centre_px: tuple[float, float] | None
                     ) -> tuple[int, int] | None:
        """Where the recorded part of a frame starts (0, 0 for a full frame), or None when
        frames are not recorded. ROI crops are centred on ``centre_px`` when it is known."""
        if self.writer is None:
            return None
        if self.frames_mode != "roi" or centre_px is None or not all(
                math.isfinite(c) for c in centre_px):
            return 0, 0
        half = self.roi_size_px // 2
        height, width = shape
        x0 = int(min(max(round(centre_px[0]) - half, 0), max(width - self.roi_size_px, 0)))
        y0 = int(min(max(round(centre_px[1]) - half, 0), max(height - self.roi_size_px, 0)))
        return x0, y0

    def crop(self, image: NDArray[Any], origin: tuple[int, int]) -> NDArray[Any]:
        """What is recorded of a frame: the whole frame, or the crop starting at ``origin``
        (a copy: the camera may reuse its buffer)."""
        x0, y0 = origin
        if self.frames_mode == "full":
            return np.array(image)
        return np.array(image[y0:y0 + self.roi_size_px, x0:x0 + self.roi_size_px])

    def write_step(self, step: Step) -> None:
        self._steps.write(dumps(step.to_json()) + "\n")
        self._steps.flush()

    def close(self, summary: dict[str, Any] | None = None) -> None:
        """Close the steps file, write summary.json (if given), then let the frame writer
        finish (at most a few seconds). Idempotent."""
        if not self._steps.closed:
            self._steps.close()
        if summary is not None:  # the run's own folder by name: a recording may be moved
            summary = summary | {"record_dir": self.path.name}
            write_atomic(self.path / "summary.json", json.dumps(json_safe(summary), indent=2))
        if self.writer is not None and self.writer.is_alive():
            self.writer.stop()


def read_steps(run_dir: Path, bad_lines: list[int] | None = None) -> list[Step]:
    """The steps of a run directory, typed. A line that is not a step (a torn last line
    after a crash, bytes that are not UTF-8, garbage, a line longer than
    :data:`~navctl.controller.inputs.MAX_STEP_LINE_BYTES`) is skipped and its number appended
    to ``bad_lines``; the lines after it are kept. More than
    :data:`~navctl.controller.inputs.MAX_STEP_LINES` lines: InputFileError."""
    steps: list[Step] = []
    path = run_dir / "steps.jsonl"
    try:
        with open(path, "rb") as fh:
            number = 0
            while raw := fh.readline(MAX_STEP_LINE_BYTES + 1):
                number += 1
                if number > MAX_STEP_LINES:
                    raise InputFileError(f"{path}: more than {MAX_STEP_LINES} lines, the "
                                         "most navctl reads of one run")
                if len(raw) > MAX_STEP_LINE_BYTES and not raw.endswith(b"\n"):
                    while (rest := fh.readline(MAX_STEP_LINE_BYTES + 1)) and \
                            not rest.endswith(b"\n"):
                        pass  # skip the rest of an overlong line, in bounded pieces
                    if bad_lines is not None:
                        bad_lines.append(number)
                    continue
                if not raw.strip():
                    continue
                try:
                    steps.append(Step.from_json(parse_json(raw, str(path))))
                except (InputFileError, ValueError, TypeError):
                    if bad_lines is not None:
                        bad_lines.append(number)
    except OSError as exc:
        raise InputFileError(f"{path}: cannot be read ({exc})") from None
    return steps
