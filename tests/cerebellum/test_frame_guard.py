"""The cerebellum's frame functions (shared/frames.py underneath): bombs are refused from their header."""

from __future__ import annotations

import pytest

from bench.bombs import good_jpeg, jpeg_bomb, png_bomb
from services.cerebellum import logic
from services.cerebellum.logic import FrameError
from shared.messages import CameraFrame, EnhancedFrame


@pytest.mark.parametrize(("data", "encoding"), [(png_bomb(), "png"), (jpeg_bomb(), "jpeg")])
def test_a_bomb_declared_640x480_is_refused_on_arrival_and_on_use(data: bytes, encoding: str) -> None:
    bomb = EnhancedFrame(seq=1, width=640, height=480, encoding=encoding, data=data)  # type: ignore[arg-type]
    assert logic.frame_header_problem(bomb) == "too_large"
    for use in (
        lambda: logic.frame_to_jpeg(bomb),
        lambda: logic.make_snapshot(bomb, 160, 120, 40),
        lambda: logic.frame_image(bomb),
    ):
        with pytest.raises(FrameError) as e:
            use()
        assert e.value.reason == "too_large"


def test_arrival_check_reads_the_real_size() -> None:
    data = good_jpeg(64, 48)
    assert logic.frame_header_problem(CameraFrame(seq=1, width=64, height=48, data=data)) == ""
    assert logic.frame_header_problem(CameraFrame(seq=1, width=48, height=64, data=data)) == "shape_mismatch"
    assert (
        logic.frame_header_problem(CameraFrame(seq=1, width=64, height=48, encoding="png", data=data))
        == "encoding"
    )
