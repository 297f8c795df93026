"""Frames from files: a single image, a multi-page TIFF, a folder of images, or a video.

Every frame comes out as a 2-D uint8 or uint16 grey array (colour is converted to grey, other
pixel types are refused), in file order (folders: by name, numbers compared as numbers). A file
that is not an image or a video OpenCV can read raises :class:`InputFileError` naming it.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from hardware.errors import InputFileError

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
    return np.ascontiguousarray(frame)


def _natural_key(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def image_files(folder: Path) -> list[Path]:
    """The image files in ``folder``, in natural order."""
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
                   and p.is_file()), key=_natural_key)


def iter_frames(path: str | Path) -> Iterator[NDArray[Any]]:
    """Every frame of ``path`` (image, multi-page TIFF, folder of images, video), in order."""
    path = Path(path)
    if not path.exists():
        raise InputFileError(f"{path}: no such file or folder")
    if path.is_dir():
        files = image_files(path)
        if not files:
            raise InputFileError(f"{path}: the folder holds no images "
                                 f"({', '.join(sorted(IMAGE_SUFFIXES))})")
        for file in files:
            yield from iter_frames(file)
        return
    suffix = path.suffix.lower()
    if suffix in TIFF_SUFFIXES:
        yield from _tiff_frames(path)
    elif suffix in VIDEO_SUFFIXES or (suffix not in IMAGE_SUFFIXES
                                      and not cv2.haveImageReader(str(path))):
        yield from _video_frames(path)
    else:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise InputFileError(f"{path}: not an image OpenCV can read")
        yield to_grey(image, str(path))


_TIFF_MAGIC = (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+")


def _tiff_frames(path: Path) -> Iterator[NDArray[Any]]:
    """Pages of a TIFF, one at a time: via tifffile, or via OpenCV when tifffile cannot decode
    the compression (OpenCV writes LZW, which tifffile reads only with imagecodecs)."""
    with open(path, "rb") as fh:
        if fh.read(4) not in _TIFF_MAGIC:
            raise InputFileError(f"{path}: not a TIFF image (no TIFF header)")
    done = 0
    try:
        with tifffile.TiffFile(path) as tif:
            if not tif.pages:
                raise InputFileError(f"{path}: the TIFF holds no images")
            for page in tif.pages:
                yield from _planes(page.asarray(), path)
                done += 1
        return
    except InputFileError:
        raise
    except (tifffile.TiffFileError, OSError, ValueError, KeyError) as exc:
        if done:  # pages already delivered: do not start again from the first
            raise InputFileError(f"{path}: page {done} cannot be decoded ({exc})") from None
        reason = exc
    count = cv2.imcount(str(path))
    if count <= 0:
        raise InputFileError(f"{path}: a TIFF navctl cannot decode ({reason})")
    for index in range(count):
        ok, pages = cv2.imreadmulti(str(path), index, 1, flags=cv2.IMREAD_UNCHANGED)
        if not ok or not pages:
            raise InputFileError(f"{path}: page {index} cannot be decoded ({reason})")
        yield from _planes(pages[0], path)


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
