"""A run's frames as OME-TIFF: up to :data:`PLANES_PER_FILE` frames per file, each file a valid
OME-TIFF at every moment of the run.

Why OME-TIFF (not OME-Zarr): one file per thousand frames instead of one per frame (a 6 h run
of 43,200 ticks is 44 files, not 43,200), readable by Fiji (Bio-Formats), napari
(napari-ome-tiff/bioio), bioio and tifffile without any extra library, and writable with the
tifffile navctl already uses; and a frame appended to a TIFF is a few kB written at the file's
end, where a Zarr chunk holding many frames would be rewritten whole on every tick.

Layout of a run directory's frames::

    frames-000.ome.tif   frames 0..999 of the run (the n-th recorded frame: file n // 1000)
    frames-001.ome.tif   ...

Each file is one OME Image of SizeT planes (T = the run's recorded frames, in order): the
physical pixel size, one channel, the acquisition date (UTC, the run's start), each plane's
time (``DeltaT``: the tick's grab time minus the run's first grab time, s) and, for ROI crops,
each crop's offset in the full frame (``PositionX``/``PositionY``, µm, image axes: x = column,
y = row, origin at the centre of pixel (0, 0)), and the run's ``[experiment]`` metadata and note
as a MapAnnotation and the Image's Description. Each step in steps.jsonl names its frame
(``frame_file``, ``frame_plane``) and its crop's offset in px (``frame_x0_px``, ``frame_y0_px``).

Crash safety: a frame is appended to the file and flushed, and only then does the file's OME-XML
(kept in a space reserved in the first page's ImageDescription, rewritten in place) count it. A
SIGKILL therefore leaves every file an OME-TIFF of the frames written so far; the frames still
queued for the writer thread are lost (their steps remain; replay counts them as missing).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO
from xml.sax.saxutils import escape, quoteattr

import numpy as np
import tifffile
from numpy.typing import NDArray

from navctl.hardware.errors import InputFileError

FORMAT = "ome-tiff"
PLANES_PER_FILE = 1000
PATTERN = "frames-{:03d}.ome.tif"
#: Room for the OME-XML in a file's first page: the header and annotations (bounded below) and
#: about 200 bytes a plane.
_HEADER_BYTES = 40_000
_PLANE_BYTES = 220
_RESERVE = _HEADER_BYTES + _PLANE_BYTES * PLANES_PER_FILE
#: The most of the run's metadata (its [experiment] table and note) an OME file carries.
MAX_METADATA_CHARS = 16_000


@dataclass(frozen=True)
class FrameRef:
    """Where a recorded frame is: the file (its name in the run directory) and the plane."""

    file: str
    plane: int


class FrameLayout:
    """Assigns each recorded frame its file and plane (in the recorder's thread, so that the
    step can say where its frame is before the frame is written): a new file every
    :data:`PLANES_PER_FILE` frames, or when the frames' shape or type changes."""

    def __init__(self) -> None:
        self.files = 0
        self.plane = 0
        self._kind: tuple[tuple[int, ...], str] | None = None

    def place(self, shape: tuple[int, ...], dtype: Any) -> FrameRef:
        kind = (tuple(shape), str(np.dtype(dtype)))
        if self._kind is None or kind != self._kind or self.plane >= PLANES_PER_FILE:
            if self._kind is not None:
                self.files += 1
            self._kind, self.plane = kind, 0
        ref = FrameRef(PATTERN.format(self.files), self.plane)
        self.plane += 1
        return ref


@dataclass(frozen=True)
class RunMetadata:
    """What every OME file of a run says of the run."""

    name: str
    started_utc: str
    pixel_size_um: float
    experiment: Mapping[str, str]
    note: str = ""


class OmeTiffFile:
    """One file being written: frames appended, each then counted by the OME-XML."""

    def __init__(self, path: Path, shape: tuple[int, ...], dtype: Any,
                 run: RunMetadata) -> None:
        self.path, self.shape, self.dtype, self.run = path, shape, np.dtype(dtype), run
        self.planes: list[tuple[float, tuple[int, int]]] = []
        self._fh: BinaryIO = open(path, "w+b")  # noqa: SIM115 (kept open: frames come later)
        self._tiff = tifffile.TiffWriter(self._fh, bigtiff=True)
        self._offset: int | None = None

    def append(self, image: NDArray[Any], delta_t_s: float, origin_px: tuple[int, int]) -> None:
        first = self._offset is None
        self._tiff.write(image, photometric="minisblack", metadata=None, contiguous=False,
                         description=" " * _RESERVE if first else None)
        self._fh.flush()
        if first:  # where the reserved description is: rewritten in place from now on
            with tifffile.TiffFile(self.path) as tif:
                page = tif.pages.first
                self._offset = page.tags["ImageDescription"].valueoffset
        self.planes.append((delta_t_s, origin_px))
        self._write_xml()

    def _write_xml(self) -> None:
        assert self._offset is not None
        xml = ome_xml(self.run, self.shape, self.dtype, self.planes)
        if len(xml) > _RESERVE:  # cannot happen with the bounds above; never corrupt a file
            raise InputFileError(f"{self.path}: the OME metadata outgrew its reserved space")
        end = self._fh.tell()
        self._fh.seek(self._offset)
        self._fh.write(xml + b" " * (_RESERVE - len(xml)))
        self._fh.seek(end)
        self._fh.flush()

    def close(self) -> None:
        try:
            self._tiff.close()
        finally:
            self._fh.close()


def ome_xml(run: RunMetadata, shape: tuple[int, ...], dtype: np.dtype[Any],
            planes: list[tuple[float, tuple[int, int]]]) -> bytes:
    """The OME-XML of one file (ASCII: other characters as XML references)."""
    rows, cols = shape[:2]
    pixel = run.pixel_size_um
    kind = {"uint8": "uint8", "uint16": "uint16"}.get(str(dtype), str(dtype))
    items = [(k, v) for k, v in run.experiment.items()] + ([("note", run.note)]
                                                           if run.note else [])
    described = "; ".join(f"{k}: {v}" for k, v in items)[:MAX_METADATA_CHARS]
    plane_xml = "".join(
        f'<Plane TheZ="0" TheC="0" TheT="{t}" DeltaT="{dt:.6f}" DeltaTUnit="s" '
        f'PositionX="{x0 * pixel:.6f}" PositionXUnit="µm" PositionY="{y0 * pixel:.6f}" '
        'PositionYUnit="µm"/>' for t, (dt, (x0, y0)) in enumerate(planes))
    annotation = ""
    ref = ""
    if items:
        pairs = "".join(f"<M K={quoteattr(k[:200])}>{escape(v[:2000])}</M>"
                        for k, v in items)[:MAX_METADATA_CHARS]
        annotation = ('<StructuredAnnotations><MapAnnotation ID="Annotation:0" '
                      f'Namespace="navctl.experiment"><Value>{pairs}</Value></MapAnnotation>'
                      "</StructuredAnnotations>")
        ref = '<AnnotationRef ID="Annotation:0"/>'
    xml = (
        '<?xml version="1.0" encoding="UTF-8"?>'
        '<OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06" '
        'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
        'xsi:schemaLocation="http://www.openmicroscopy.org/Schemas/OME/2016-06 '
        'http://www.openmicroscopy.org/Schemas/OME/2016-06/ome.xsd" Creator="navctl">'
        f"<Image ID=\"Image:0\" Name={quoteattr(run.name)}>"
        f"<AcquisitionDate>{escape(run.started_utc[:19])}</AcquisitionDate>"
        + (f"<Description>{escape(described)}</Description>" if described else "")
        + f'<Pixels ID="Pixels:0" DimensionOrder="XYCZT" Type="{kind}" SizeX="{cols}" '
        f'SizeY="{rows}" SizeC="1" SizeZ="1" SizeT="{len(planes)}" '
        f'PhysicalSizeX="{pixel}" PhysicalSizeXUnit="µm" PhysicalSizeY="{pixel}" '
        'PhysicalSizeYUnit="µm">'
        '<Channel ID="Channel:0:0" Name="bright field" SamplesPerPixel="1"><LightPath/>'
        "</Channel>"
        f'<TiffData IFD="0" PlaneCount="{len(planes)}"/>' + plane_xml + "</Pixels>" + ref
        + "</Image>" + annotation + "</OME>")
    return xml.encode("ascii", "xmlcharrefreplace")


class FrameFiles:
    """The frames of a run directory, either format: OME-TIFF files (``frame_file`` and
    ``frame_plane`` in the step) or, in runs of earlier navctl, one TIFF per tick
    (``frames/NNNNNN.tif``). Files are opened once and kept open; :meth:`close` closes them."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self._open: dict[str, tifffile.TiffFile] = {}

    def read(self, tick: int, ref: FrameRef | None) -> NDArray[Any]:
        """The frame (or crop) recorded for the step: FileNotFoundError when it was not
        recorded (or is lost), InputFileError when its file is damaged."""
        from navctl.hardware.files import to_grey

        if ref is None:
            path = self.run_dir / "frames" / f"{tick:06d}.tif"
            if not path.is_file():
                raise FileNotFoundError(path)
            try:
                return to_grey(tifffile.imread(path), str(path))
            except InputFileError:
                raise
            except (OSError, ValueError, KeyError, tifffile.TiffFileError) as exc:
                raise InputFileError(f"{path}: a damaged frame ({exc})") from None
        path = self.run_dir / Path(ref.file).name  # a name in the run directory, nothing else
        if ref.file not in self._open:
            if not path.is_file():
                raise FileNotFoundError(path)
            try:
                self._open[ref.file] = tifffile.TiffFile(path)
            except (OSError, ValueError, tifffile.TiffFileError) as exc:
                raise InputFileError(f"{path}: a damaged frame file ({exc})") from None
        tif = self._open[ref.file]
        if not 0 <= ref.plane < len(tif.pages):
            raise FileNotFoundError(f"{path}: plane {ref.plane}")
        try:
            page = tif.pages[ref.plane]
            return to_grey(page.asarray(), f"{path} plane {ref.plane}")
        except InputFileError:
            raise
        except (OSError, ValueError, KeyError, IndexError, tifffile.TiffFileError) as exc:
            raise InputFileError(f"{path}: plane {ref.plane} is damaged ({exc})") from None

    def close(self) -> None:
        for tif in self._open.values():
            tif.close()
        self._open.clear()


def written_files(run_dir: Path) -> list[Path]:
    """The OME-TIFF frame files of a run directory, in order."""
    return sorted(p for p in run_dir.glob("frames-*.ome.tif") if p.is_file())

