"""Frames from every kind of file navctl reads, and clear errors for the rest."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

from navctl.hardware.errors import InputFileError
from navctl.hardware.files import iter_frames, video_fps


def frames(n: int, dtype=np.uint8) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    top = 255 if dtype == np.uint8 else 65535
    return [rng.integers(0, top, (40, 48), dtype=dtype) for _ in range(n)]


def test_multipage_tiff_written_by_tifffile_8_and_16_bit(tmp_path):
    for dtype in (np.uint8, np.uint16):
        path = tmp_path / f"stack_{np.dtype(dtype).name}.tif"
        original = frames(3, dtype)
        tifffile.imwrite(path, np.stack(original), photometric="minisblack")
        read = list(iter_frames(path))
        assert len(read) == 3 and read[0].dtype == dtype
        np.testing.assert_array_equal(read[2], original[2])


def test_multipage_tiff_written_by_opencv_lzw(tmp_path):
    path = tmp_path / "cv.tif"
    original = frames(4)
    assert cv2.imwritemulti(str(path), original)
    read = list(iter_frames(path))
    assert len(read) == 4
    np.testing.assert_array_equal(read[3], original[3])


def test_single_images_and_colour_become_grey(tmp_path):
    grey = frames(1)[0]
    cv2.imwrite(str(tmp_path / "a.png"), grey)
    np.testing.assert_array_equal(next(iter_frames(tmp_path / "a.png")), grey)
    colour = np.dstack([grey, grey, grey])
    cv2.imwrite(str(tmp_path / "c.png"), colour)
    out = next(iter_frames(tmp_path / "c.png"))
    assert out.shape == grey.shape and abs(int(out[5, 5]) - int(grey[5, 5])) <= 1


def test_a_folder_is_read_in_natural_order(tmp_path):
    for k in (10, 2, 1):
        cv2.imwrite(str(tmp_path / f"frame_{k}.png"), np.full((16, 16), k, np.uint8))
    (tmp_path / "notes.txt").write_text("ignored")
    assert [int(f[0, 0]) for f in iter_frames(tmp_path)] == [1, 2, 10]


def test_a_video_is_read_frame_by_frame(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 2.0, (64, 48), False)
    for k in range(5):
        writer.write(np.full((48, 64), 40 * k, np.uint8))
    writer.release()
    read = list(iter_frames(path))
    assert len(read) == 5 and read[0].shape == (48, 64) and read[0].dtype == np.uint8
    assert abs(int(read[4].mean()) - 160) < 5
    assert video_fps(path) == pytest.approx(2.0)


@pytest.mark.parametrize("name, content, message", [
    ("junk.tif", b"not an image", "not a TIFF"),
    ("junk.png", b"not an image", "not an image"),
    ("junk.dat", b"not an image", "not an image or a video"),
    ("junk.avi", b"\x00" * 100, "not an image or a video"),
])
def test_files_that_are_not_images_raise_input_file_error(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputFileError, match=message):
        list(iter_frames(path))


def test_missing_paths_and_empty_folders(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        list(iter_frames(tmp_path / "nope.tif"))
    with pytest.raises(InputFileError, match="holds no images"):
        list(iter_frames(tmp_path))


def test_float_images_are_refused(tmp_path):
    path = tmp_path / "float.tif"
    tifffile.imwrite(path, np.zeros((16, 16), np.float32))
    with pytest.raises(InputFileError, match="pixel type float32"):
        list(iter_frames(path))
