"""One suite for every Camera (file, OpenCV, simulated), then each one's own behaviour."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
import tifffile

from navctl.hardware import cameras
from navctl.hardware.cameras import FileCamera, OpenCVCamera
from navctl.hardware.errors import CameraTimeoutError, EndOfStreamError
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.rig import SimRig, SimRigSettings


def write_stack(path, n: int = 6):
    frames = [np.full((32, 40), 10 * k, np.uint8) for k in range(n)]
    tifffile.imwrite(path, np.stack(frames), photometric="minisblack")
    return frames


def write_video(path, n: int = 6):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (40, 32), False)
    for k in range(n):
        writer.write(np.full((32, 40), (8 * k) % 256, np.uint8))
    writer.release()


VIDEO_CAPTURE = cv2.VideoCapture


class LiveCapture:
    """OpenCV's capture of a video file, paced like a live camera (a frame every 20 ms):
    read unpaced, a file is over before the first grab on a loaded machine, and the next grab
    rightly finds the end of the stream."""

    def __init__(self, source):
        self.inner = VIDEO_CAPTURE(source)

    def read(self):
        time.sleep(0.02)
        return self.inner.read()

    def __getattr__(self, name):
        return getattr(self.inner, name)


@pytest.fixture(params=["file", "opencv", "sim"])
def camera(request, tmp_path, monkeypatch):
    if request.param == "file":
        write_stack(tmp_path / "s.tif")
        clock = VirtualClock()
        return FileCamera(tmp_path / "s.tif", 0.5, clock, clock.sleep)
    if request.param == "opencv":
        write_video(tmp_path / "v.avi", n=500)
        monkeypatch.setattr(cameras.cv2, "VideoCapture", LiveCapture)
        return OpenCVCamera(str(tmp_path / "v.avi"))
    clock = VirtualClock()
    return SimRig(SimRigSettings(width_px=128, height_px=96), clock=clock,
                  sleep=clock.sleep).camera()


def test_every_camera_gives_newer_grey_frames_and_works_as_a_context_manager(camera):
    with camera as cam:
        first = cam.grab(timeout_s=2.0)
        second = cam.grab(timeout_s=2.0)
    assert first.image.ndim == 2 and first.image.dtype == np.uint8
    assert second.index > first.index and second.timestamp_s >= first.timestamp_s
    assert cam.dropped_frames >= 0


def test_a_file_camera_plays_frames_at_their_time_and_drops_the_overtaken(tmp_path):
    frames = write_stack(tmp_path / "s.tif")
    clock = VirtualClock()
    with FileCamera(tmp_path / "s.tif", 0.5, clock, clock.sleep) as cam:
        f0 = cam.grab()
        assert f0.index == 0 and f0.timestamp_s == 0.0
        f1 = cam.grab()  # waits (virtually) for frame 1
        assert (f1.index, clock()) == (1, 0.5)
        clock.sleep(1.1)  # frames 2 and 3 are out; 3 is the newest
        f3 = cam.grab()
        assert f3.index == 3 and cam.dropped_frames == 1
        np.testing.assert_array_equal(f3.image, frames[3])
        clock.sleep(10)
        last = cam.grab()
        assert last.index == 5 and cam.dropped_frames == 2
        with pytest.raises(EndOfStreamError, match="end of the recording"):
            cam.grab()


def test_a_file_camera_times_out_when_the_next_frame_is_late(tmp_path):
    write_stack(tmp_path / "s.tif")
    clock = VirtualClock()
    with FileCamera(tmp_path / "s.tif", 5.0, clock, clock.sleep) as cam:
        cam.grab()
        with pytest.raises(CameraTimeoutError, match="no new frame within 1"):
            cam.grab(timeout_s=1.0)
        assert clock() == 1.0


def test_an_opencv_camera_keeps_only_the_newest_frame(tmp_path):
    write_video(tmp_path / "v.avi", n=30)
    with OpenCVCamera(str(tmp_path / "v.avi")) as cam:
        seen = []
        try:
            while True:
                seen.append(cam.grab(timeout_s=2.0).index)
        except EndOfStreamError:
            pass
    assert seen == sorted(set(seen)) and seen[-1] == 29
    assert len(seen) + cam.dropped_frames == 30


def test_an_opencv_camera_that_cannot_open_says_so():
    from navctl.hardware.errors import CameraError

    with pytest.raises(CameraError, match="cannot open camera"):
        OpenCVCamera("/no/such/video.avi").open()
