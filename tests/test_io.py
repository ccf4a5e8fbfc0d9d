"""Image reading and writing at the boundary: clear errors, atomic writes."""

from __future__ import annotations

import numpy as np
import pytest

from panelrectify.errors import InvalidInputError
from panelrectify.io import atomic_path, check_image, read_image, write_image


def test_tiff_round_trip_keeps_uint16(tmp_path):
    img = (np.arange(12 * 10, dtype=np.uint16).reshape(12, 10) * 30).astype(np.uint16)
    write_image(tmp_path / "a.tiff", img)
    back = read_image(tmp_path / "a.tiff")
    assert back.dtype == np.uint16 and np.array_equal(back, img)


def test_png_grey_colour_is_reduced_and_real_colour_refused(tmp_path):
    import cv2

    grey = np.random.default_rng(1).integers(0, 255, (20, 30), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), np.dstack([grey] * 3))
    assert np.array_equal(read_image(tmp_path / "g.png"), grey)
    col = np.dstack([grey, grey // 2, grey]).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "c.png"), col)
    with pytest.raises(InvalidInputError, match="colour image .* convert it to grey"):
        read_image(tmp_path / "c.png")
    assert read_image(tmp_path / "c.png", mono=False).shape == (20, 30, 3)


@pytest.mark.parametrize(
    "content, match",
    [(b"", "is empty"), (b"II*\x00garbage", "cannot decode"), (b"hello world", "cannot decode")],
)
def test_bad_files_give_one_clear_error(tmp_path, content, match):
    for name in ("x.tiff", "x.png"):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(InvalidInputError, match=match):
            read_image(tmp_path / name)


def test_truncated_tiff_is_refused(tmp_path):
    img = np.ones((200, 300), np.uint16)
    write_image(tmp_path / "t.tiff", img)
    data = (tmp_path / "t.tiff").read_bytes()
    (tmp_path / "t.tiff").write_bytes(data[: len(data) // 3])
    with pytest.raises(InvalidInputError, match="cannot decode|complete"):
        read_image(tmp_path / "t.tiff")


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(InvalidInputError, match="does not exist"):
        read_image(tmp_path / "nope.tiff")
    with pytest.raises(InvalidInputError, match="is a folder"):
        read_image(tmp_path)


def test_check_image_names_the_problem():
    with pytest.raises(InvalidInputError, match="dtype int32"):
        check_image(np.zeros((4, 4), np.int32))
    with pytest.raises(InvalidInputError, match="expected a mono"):
        check_image(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="NaN or inf"):
        check_image(np.array([[0, np.nan], [1, 2]], np.float32))
    with pytest.raises(InvalidInputError, match="is 5x4 px .* expected 6x4"):
        check_image(np.zeros((4, 5), np.uint8), shape=(4, 6))
    with pytest.raises(InvalidInputError, match="numpy array"):
        check_image([[1, 2], [3, 4]])


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InvalidInputError, match="does not exist; create it first"):
        with atomic_path(tmp_path / "no" / "x.bin"):
            pass
