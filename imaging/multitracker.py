"""Follow every particle of a sequence of frames, each with an id that stays with it.

Each frame: every particle is detected (:func:`~navctl.imaging.pipeline.analyze_all`, the
full frame), each live track predicts where its particle is, and detections are linked to
tracks by the optimal assignment (:func:`scipy.optimize.linear_sum_assignment`) of the least
total squared distance between prediction and detection, within a bounded jump.

The choices, and why:

* **Prediction: constant velocity.** A track predicts its particle at the last position plus
  its velocity times the frames since (the velocity: the mean displacement per frame,
  smoothed over frames, ``velocity_smoothing``; 0 for a new track). A swimmer keeps its
  heading for many frames (the paper's particle turns by rotational diffusion over about
  1 / D_R = 120 s; a frame is 0.5 s), so when two particles pass close and fast, each
  prediction lies ahead on its own path, where the nearest last position can be the other
  particle's, and the assignment does not swap them. For a purely diffusing particle the
  prediction is about as good as the last position (the smoothing averages the noise of the
  displacements). A Kalman filter would weigh the two better, at the price of a noise model
  to calibrate; at the paper's speeds (a pixel or less a frame) the difference is far below
  the bound.
* **Bounded jump.** A detection farther than ``max_jump_px`` (the imaging settings') from a
  track's prediction is never linked to it; the bound grows with the frames the track has
  been missing, ``max_jump_px x (1 + missed)``, as for the single :class:`Tracker`.
* **Optimal assignment of the likeliest links.** A link costs its negative log-likelihood
  under a Gaussian spread of the prediction, sigma = a third of the bound: r² / (2 sigma²)
  + 2 ln(1 + missed), so a track seen last frame beats one that has been coasting for the
  same detection, and a coasting track's wide bound does not let it take a particle whose
  own track sees it. Leaving a track or a detection unlinked costs half of a link at the
  bound of a track missing ``keep_frames`` frames, so an isolated particle within the bound
  always links.
* **Touching particles.** A blob of two (or more) touching particles is split into as many
  MERGED detections (their shares of the blob), each linked like any other, so both ids
  are held through the contact; their positions update the tracks, their velocities are
  kept (a share is a rougher position than a particle's own silhouette). EDGE detections
  (cut by the frame's border) likewise.
* **Missing particles.** A track not linked in a frame coasts on its prediction and is kept
  for ``keep_frames`` frames (its id is kept if the particle comes back within its growing
  bound); then it ends. A detection linked to no track starts a new one, with a new id:
  ids are 0, 1, 2, ... in the order tracks start (within a frame, in reading order), never
  reused.

Coordinates: frame pixels, x = column, y = row, origin at the centre of pixel (0, 0), y down;
:meth:`MultiTracker.update` adds the crop's ``origin_px`` so that tracks live in the full
frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from navctl.imaging.detection import Detection, Status
from navctl.imaging.pipeline import DEFAULT_SETTINGS, analyze_all
from navctl.imaging.settings import ImagingSettings

#: The cost of a link no assignment may take (beyond the bound; scipy accepts inf).
_NEVER = math.inf


@dataclass
class Track:
    """One particle's track: its id, where it was last seen (frame px) and how it moves."""

    id: int
    x_px: float
    y_px: float
    #: mean displacement per frame (px), smoothed; 0 until the particle was seen twice
    vx_px: float = 0.0
    vy_px: float = 0.0
    #: frames since the particle was last seen, minus one (0 right after a detection)
    missed: int = 0
    #: frames the particle was detected in (any status), and the first frame's index
    seen: int = 1
    first_frame: int = 0
    #: whether the last detection was FOUND (a clean position, good for a velocity)
    clean: bool = True
    moving: bool = False

    def predicted(self) -> tuple[float, float]:
        """Where the particle is expected in the next frame (constant velocity)."""
        frames = self.missed + 1
        return self.x_px + self.vx_px * frames, self.y_px + self.vy_px * frames


@dataclass(frozen=True)
class Tracked:
    """A track's result for one frame: its id and its detection (NOT_FOUND, with NaNs, when
    the particle was not seen in this frame and the track is kept)."""

    id: int
    detection: Detection


class MultiTracker:
    """Detect every particle of each frame and give each an id that stays with it.

    Parameters
    ----------
    settings : ImagingSettings
        The detection's settings; ``max_jump_px`` bounds a particle's move per frame.
    keep_frames : int
        Frames a track is kept while its particle is not seen (then it ends).
    velocity_smoothing : float
        Weight in (0, 1] of the newest displacement in a track's velocity.

    Examples
    --------
    >>> tracker = MultiTracker()
    >>> for frame in frames:  # doctest: +SKIP
    ...     for item in tracker.update(frame):
    ...         print(item.id, item.detection.status.value, item.detection.x_px)
    """

    def __init__(self, settings: ImagingSettings = DEFAULT_SETTINGS, keep_frames: int = 5,
                 velocity_smoothing: float = 0.5) -> None:
        if keep_frames < 0:
            raise ValueError(f"keep_frames must be >= 0, got {keep_frames!r}")
        if not 0.0 < velocity_smoothing <= 1.0:
            raise ValueError(f"velocity_smoothing must be in (0, 1], got "
                             f"{velocity_smoothing!r}")
        self.settings = settings
        self.keep_frames = keep_frames
        self.velocity_smoothing = velocity_smoothing
        #: the live tracks, by id
        self.tracks: dict[int, Track] = {}
        self.frame = 0  # the index of the next frame
        self._next_id = 0

    def reset(self) -> None:
        """Forget every track (ids go on from where they were: none is reused)."""
        self.tracks.clear()

    def skip(self, frames: int = 1) -> None:
        """``frames`` frames are missing (not recorded, damaged): every particle may have
        moved that much farther; tracks missing longer than ``keep_frames`` end."""
        for track in self.tracks.values():
            track.missed += frames
        self.frame += frames
        self._end_lost()

    def update(self, frame: NDArray[Any], origin_px: tuple[int, int] = (0, 0)
               ) -> list[Tracked]:
        """Detect every particle in ``frame`` (a crop whose top-left pixel is ``origin_px``
        in the full frame) and link them: one :class:`Tracked` per live track, by id."""
        detections = analyze_all(frame, self.settings)
        if origin_px != (0, 0):
            detections = [replace(d, x_px=d.x_px + origin_px[0], y_px=d.y_px + origin_px[1])
                          for d in detections]
        return self.link(detections)

    def link(self, detections: Sequence[Detection]) -> list[Tracked]:
        """Link one frame's ``detections`` (full-frame px, any order; NOT_FOUND ones and
        those without a position are ignored) to the tracks: one :class:`Tracked` per live
        track after this frame, by id."""
        usable = [d for d in detections if d.status is not Status.NOT_FOUND
                  and math.isfinite(d.x_px) and math.isfinite(d.y_px)]
        usable.sort(key=lambda d: (d.y_px, d.x_px))
        tracks = list(self.tracks.values())
        pairs = self._assign(tracks, usable)
        linked: dict[int, Detection] = {}
        for t, d in pairs:
            self._move(tracks[t], usable[d])
            linked[tracks[t].id] = usable[d]
        for track in tracks:
            if track.id not in linked:
                track.missed += 1
        taken = {d for _, d in pairs}
        for index, detection in enumerate(usable):
            if index not in taken:
                track = Track(self._next_id, detection.x_px, detection.y_px,
                              first_frame=self.frame,
                              clean=detection.status is Status.FOUND)
                self.tracks[track.id] = track
                linked[track.id] = detection
                self._next_id += 1
        self.frame += 1
        self._end_lost()
        missing = Detection(Status.NOT_FOUND)
        return [Tracked(i, linked.get(i, missing)) for i in sorted(self.tracks)]

    # -- the parts ----------------------------------------------------------------------------

    def _bound_px(self, track: Track) -> float:
        return self.settings.max_jump_px * (1 + track.missed)

    def _assign(self, tracks: list[Track], detections: list[Detection]
                ) -> list[tuple[int, int]]:
        """(track index, detection index) of the optimal assignment (see the module)."""
        n, m = len(tracks), len(detections)
        if not n or not m:
            return []
        predicted = np.array([t.predicted() for t in tracks])
        at = np.array([(d.x_px, d.y_px) for d in detections])
        squared = ((predicted[:, None, :] - at[None, :, :]) ** 2).sum(axis=2)
        # the spread of a track's prediction: a third of its bound
        missed = np.array([t.missed for t in tracks], np.float64)
        sigma = self.settings.max_jump_px / 3 * (1 + missed)
        link = squared / (2 * sigma[:, None] ** 2) + 2 * np.log1p(missed)[:, None]
        link[squared > (3 * sigma[:, None]) ** 2] = _NEVER
        # The (n + m) square problem: a track may stay unlinked (its diagonal block), a
        # detection may start a track (its own), each at half the cost of a link at the
        # bound of a track missing keep_frames frames.
        alone = (4.5 + 2 * math.log1p(self.keep_frames)) / 2
        cost = np.full((n + m, m + n), _NEVER)
        cost[:n, :m] = link
        cost[:n, m:][np.diag_indices(n)] = alone
        cost[n:, :m][np.diag_indices(m)] = alone
        cost[n:, m:] = 0.0
        rows, columns = linear_sum_assignment(cost)
        return [(int(r), int(c)) for r, c in zip(rows, columns, strict=True)
                if r < n and c < m and link[r, c] < _NEVER]

    def _move(self, track: Track, detection: Detection) -> None:
        """The track's particle was seen at ``detection``."""
        frames = track.missed + 1
        clean = detection.status is Status.FOUND
        if clean and track.clean:  # two clean positions: a displacement to learn from
            vx = (detection.x_px - track.x_px) / frames
            vy = (detection.y_px - track.y_px) / frames
            a = self.velocity_smoothing if track.moving else 1.0
            track.vx_px += a * (vx - track.vx_px)
            track.vy_px += a * (vy - track.vy_px)
            track.moving = True
        track.x_px, track.y_px = detection.x_px, detection.y_px
        track.missed = 0
        track.seen += 1
        track.clean = clean

    def _end_lost(self) -> None:
        for key in [k for k, t in self.tracks.items() if t.missed > self.keep_frames]:
            del self.tracks[key]
