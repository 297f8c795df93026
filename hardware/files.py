"""Frames from files: a single image, a multi-page TIFF, a folder of images, or a video.

Every frame comes out as a 2-D uint8 or uint16 grey array of at least 8 x 8 px (colour is
converted to grey, other pixel types are refused), in file order (folders: by name, numbers
compared as numbers). A file that is not an image or a video OpenCV can read raises
:class:`InputFileError` naming it.

Damage: a file that is readable up to a point (a multi-page TIFF cut short, a page that does
not decode) gives its good frames first; then, when the caller passes a ``damage`` list, one
line describing the damage is appended to it, else :class:`InputFileError` is raised. OpenCV's
own log lines are silenced: navctl reports each problem itself, once.
"""

from __future__ import annotations

import itertools
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from navctl.hardware.errors import InputFileError

if hasattr(cv2, "utils") and hasattr(cv2.utils, "logging"):
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)

MIN_SIDE_PX = 8

IMAGE_SUFFIXES = frozenset({".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".pnm"})
TIFF_SUFFIXES = frozenset({".tif", ".tiff"})
VIDEO_SUFFIXES = frozenset({".avi", ".mp4", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv"})


def to_grey(frame: NDArray[Any], source: str = "frame") -> NDArray[Any]:
    """A 2-D uint8/uint16 grey version of ``frame`` (colour averaged as OpenCV does)."""
    if frame.dtype not in (np.uint8, np.uint16):
        raise InputFileError(
            f"{source}: pixel type {frame.dtype} is not supported; navctl reads 8- or 16-bit "
            "grey or colour images")
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    elif frame.ndim == 3 and frame.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        frame = cv2.cvtColor(frame, code)
    if frame.ndim != 2:
        raise InputFileError(f"{source}: an image of shape {frame.shape} is not a 2-D picture")
    if min(frame.shape) < MIN_SIDE_PX:
        raise InputFileError(f"{source}: a {frame.shape[1]} x {frame.shape[0]} px image is too "
                             f"small to find a particle in (at least {MIN_SIDE_PX} x "
                             f"{MIN_SIDE_PX} px)")
    return np.ascontiguousarray(frame)


def _natural_key(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def image_files(folder: Path) -> list[Path]:
    """The image files in ``folder``, in natural order."""
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
                   and p.is_file()), key=_natural_key)


@dataclass(frozen=True)
class RecordingInfo:
    """What a recording says of itself (OME-TIFF metadata): the pixel size (µm), the time of
    each frame (s, from each plane's DeltaT) or the interval between frames (s, from
    TimeIncrement), and each frame's offset in the full frame (a recording of crops, from the
    planes' PositionX/PositionY), where it has them."""

    pixel_size_um: float | None = None
    times_s: tuple[float, ...] | None = None
    interval_s: float | None = None
    #: each frame's offset in the full frame (px; a crop's PositionX/Y over the pixel size)
    origins_px: tuple[tuple[int, int], ...] | None = None


_UNITS = {"µm": 1.0, "um": 1.0, "nm": 1e-3, "mm": 1e3, "m": 1e6,
          "s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "min": 60.0}


def recording_info(path: str | Path) -> RecordingInfo:
    """The OME metadata of an OME-TIFF (as pymmcore-plus's writer and others write it); an
    empty RecordingInfo for any other file, or OME-XML that does not parse."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    if path.is_dir() or path.suffix.lower() not in TIFF_SUFFIXES:
        return RecordingInfo()
    try:
        with tifffile.TiffFile(path) as tif:
            xml = tif.ome_metadata
        if not xml:
            return RecordingInfo()
        pixels = ET.fromstring(xml).find(".//{*}Pixels")
    except (tifffile.TiffFileError, OSError, ValueError, ET.ParseError):
        return RecordingInfo()
    if pixels is None:
        return RecordingInfo()

    def value(node: Any, key: str, default_unit: str, least: float = 0.0) -> float | None:
        """The attribute in µm or s; None when missing, unreadable or not above ``least``
        (a time may be 0, a size may not)."""
        text = node.get(key)
        if text is None:
            return None
        try:
            number = float(text) * _UNITS[node.get(f"{key}Unit", default_unit)]
        except (ValueError, KeyError):
            return None
        return number if np.isfinite(number) and number >= least else None

    planes = sorted((int(p.get("TheT", 0)), value(p, "DeltaT", "s"))
                    for p in pixels.findall("{*}Plane") if p.get("DeltaT") is not None)
    times: tuple[float, ...] | None = tuple(t for _, t in planes if t is not None)
    if not times or len(times) != len(planes):
        times = None
    if times is not None and any(b < a for a, b in itertools.pairwise(times)):
        times = None  # not one time series: not to be trusted as frame times
    pixel = value(pixels, "PhysicalSizeX", "µm", 1e-9)
    located = sorted((int(p.get("TheT", 0)), value(p, "PositionX", "µm", -1e12),
                      value(p, "PositionY", "µm", -1e12)) for p in pixels.findall("{*}Plane"))
    origins: tuple[tuple[int, int], ...] | None = None
    if pixel and located and all(x is not None and y is not None for _, x, y in located):
        origins = tuple((round(x / pixel), round(y / pixel))  # type: ignore[operator]
                        for _, x, y in located)
    return RecordingInfo(pixel, times, value(pixels, "TimeIncrement", "s", 1e-9), origins)


def check_frame_source(path: str | Path) -> None:
    """InputFileError unless ``path`` yields at least one usable frame (read now)."""
    for _ in iter_frames(path, damage=[]):
        return
    raise InputFileError(f"{path}: no frames")


def iter_frames(path: str | Path, damage: list[str] | None = None) -> Iterator[NDArray[Any]]:
    """Every frame of ``path`` (image, multi-page TIFF, folder of images, video), in order;
    see the module docstring for ``damage``."""
    found: list[str] = []
    yield from _frames(Path(path), found)
    if found:
        if damage is None:
            raise InputFileError(found[0])
        damage.extend(found)


def _frames(path: Path, damage: list[str]) -> Iterator[NDArray[Any]]:
    if not path.exists():
        raise InputFileError(f"{path}: no such file or folder")
    if path.is_dir():
        files = image_files(path)
        if not files:
            raise InputFileError(f"{path}: the folder holds no images "
                                 f"({', '.join(sorted(IMAGE_SUFFIXES))})")
        for file in files:
            yield from _frames(file, damage)
        return
    suffix = path.suffix.lower()
    if suffix in TIFF_SUFFIXES:
        yield from _tiff_frames(path, damage)
    elif suffix in VIDEO_SUFFIXES or (suffix not in IMAGE_SUFFIXES
                                      and not cv2.haveImageReader(str(path))):
        yield from _video_frames(path)
    else:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise InputFileError(f"{path}: not an image OpenCV can read")
        yield to_grey(image, str(path))


_TIFF_MAGIC = (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+")


class _Complaints(logging.Handler):
    """Collects what tifffile logs about a file (it logs a broken page chain, not raises)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _tiff_frames(path: Path, damage: list[str]) -> Iterator[NDArray[Any]]:
    """Pages of a TIFF, one at a time: via tifffile, or via OpenCV when tifffile cannot decode
    the compression (OpenCV writes LZW, which tifffile reads only with imagecodecs)."""
    with open(path, "rb") as fh:
        if fh.read(4) not in _TIFF_MAGIC:
            raise InputFileError(f"{path}: not a TIFF image (no TIFF header)")
    done = 0
    complaints = _Complaints()
    tiff_log = logging.getLogger("tifffile")
    tiff_log.addHandler(complaints)
    propagate, tiff_log.propagate = tiff_log.propagate, False  # reported once, by navctl
    try:
        with tifffile.TiffFile(path) as tif:
            pages = list(tif.pages)  # walks the page chain: a broken one is complained about
            if not pages:
                raise InputFileError(f"{path}: the TIFF holds no images")
            for page in pages:
                data = page.asarray()
                yield from _planes(data, path)
                done += 1
        if complaints.messages:
            damage.append(f"{path}: truncated or damaged after page {done} "
                          f"({complaints.messages[0]}); {done} page(s) read")
        return
    except InputFileError:
        raise
    except (tifffile.TiffFileError, OSError, ValueError, KeyError) as exc:
        if done:  # pages already delivered: keep them, report the rest
            damage.append(f"{path}: truncated or damaged: page {done} cannot be decoded "
                          f"({exc}); {done} page(s) read")
            return
        reason = exc
    finally:
        tiff_log.removeHandler(complaints)
        tiff_log.propagate = propagate
    count = cv2.imcount(str(path))
    if count <= 0:
        raise InputFileError(f"{path}: a TIFF navctl cannot decode ({reason})")
    for index in range(count):
        ok, decoded = cv2.imreadmulti(str(path), index, 1, flags=cv2.IMREAD_UNCHANGED)
        if not ok or not decoded:
            if index == 0:
                raise InputFileError(f"{path}: page 0 cannot be decoded ({reason})")
            damage.append(f"{path}: truncated or damaged: page {index} cannot be decoded; "
                          f"{index} page(s) read")
            return
        yield from _planes(decoded[0], path)


def _planes(data: NDArray[Any], path: Path) -> Iterator[NDArray[Any]]:
    if data.ndim == 3 and data.shape[2] not in (1, 3, 4):
        for plane in data:  # a stack stored as one page
            yield to_grey(plane, str(path))
    else:
        yield to_grey(data, str(path))


def _video_frames(path: Path) -> Iterator[NDArray[Any]]:
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise InputFileError(f"{path}: not an image or a video OpenCV can read")
        count = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            count += 1
            yield to_grey(frame, str(path))
        if count == 0:
            raise InputFileError(f"{path}: not an image or a video OpenCV can read (no frames)")
    finally:
        capture.release()


def video_fps(path: str | Path) -> float | None:
    """The frame rate a video file declares, or None (images, TIFFs, unknown)."""
    path = Path(path)
    if path.is_dir() or path.suffix.lower() in IMAGE_SUFFIXES:
        return None
    capture = cv2.VideoCapture(str(path))
    try:
        fps = capture.get(cv2.CAP_PROP_FPS) if capture.isOpened() else 0.0
    finally:
        capture.release()
    return float(fps) if fps and fps > 0 else None
