"""shared/frames.py: the real size from the header before any decode, one error type, round trips."""

from __future__ import annotations

import base64
import struct
import zlib

import cv2
import numpy as np
import pytest

from bench.bombs import good_jpeg, jpeg_bomb, png_bomb
from shared import frames
from shared.frames import FrameError
from shared.messages import CameraFrame, EnhancedFrame


def jpeg(w: int = 64, h: int = 48, **flags: int) -> bytes:
    img = np.random.default_rng(w * h).integers(0, 255, (h, w, 3), dtype=np.uint8)
    params = [x for k, v in flags.items() for x in (getattr(cv2, k), v)]
    ok, buf = cv2.imencode(".jpg", img, params)
    assert ok
    return buf.tobytes()


def png(w: int = 64, h: int = 48) -> bytes:
    ok, buf = cv2.imencode(".png", np.zeros((h, w, 3), np.uint8))
    assert ok
    return buf.tobytes()


def with_segment(data: bytes, segment: bytes) -> bytes:
    """`segment` inserted right after SOI (where APPn segments go)."""
    return data[:2] + segment + data[2:]


def app_segment(marker: int, body: bytes) -> bytes:
    return bytes([0xFF, marker]) + struct.pack(">H", len(body) + 2) + body


def exif_orientation(value: int) -> bytes:
    """An APP1 EXIF segment holding only the orientation tag (big-endian TIFF, one IFD entry)."""
    tiff = b"MM\x00\x2a" + struct.pack(">I", 8) + struct.pack(">H", 1)
    tiff += struct.pack(">HHIHH", 0x0112, 3, 1, value, 0) + struct.pack(">I", 0)
    return app_segment(0xE1, b"Exif\x00\x00" + tiff)


def frame(data: bytes, w: int = 64, h: int = 48, encoding: str = "jpeg") -> CameraFrame:
    return CameraFrame(seq=1, width=w, height=h, encoding=encoding, data=data)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "data",
    [
        jpeg(),
        jpeg(IMWRITE_JPEG_PROGRESSIVE=1),
        jpeg(IMWRITE_JPEG_OPTIMIZE=1),
        with_segment(jpeg(), app_segment(0xE2, bytes(60000))),  # a big ICC-like segment
        jpeg()[:2] + b"\xff\xff\xff" + jpeg()[2:],  # fill bytes before a marker
        with_segment(jpeg(), app_segment(0xFE, b"a comment")),
        png(),
    ],
)
def test_the_header_size_is_the_decoded_size(data: bytes) -> None:
    assert frames.image_size(data) == (64, 48)
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (48, 64, 3)
    assert frames.decode_frame(frame(data, encoding=frames.sniff(data) or "jpeg")).shape == (48, 64, 3)


def test_an_exif_rotation_does_not_change_the_checked_size() -> None:
    data = with_segment(jpeg(), exif_orientation(6))  # "rotate 90"
    assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR).shape == (
        64,
        48,
        3,
    )  # OpenCV turns it
    assert frames.decode_frame(frame(data)).shape == (48, 64, 3)


@pytest.mark.parametrize(
    ("make", "size"),
    [(png_bomb, (16000, 16000)), (jpeg_bomb, (8000, 8000))],
)
def test_the_bombs_are_refused_from_their_header(make: object, size: tuple[int, int]) -> None:
    data = make()  # type: ignore[operator]
    assert len(data) < 1_000_000 and frames.image_size(data) == size
    enc = frames.sniff(data)
    for call in (
        lambda: frames.decode_frame(frame(data, 640, 480, enc)),  # type: ignore[arg-type]
        lambda: frames.decode_image(data),
        lambda: frames.frame_to_jpeg(frame(data, 640, 480, enc)),  # type: ignore[arg-type]
        lambda: frames.snapshot(frame(data, 640, 480, enc), 160, 120, 40),  # type: ignore[arg-type]
    ):
        with pytest.raises(FrameError) as e:
            call()
        assert e.value.reason == "too_large" and f"{size[0]}x{size[1]}" in str(e.value)
    assert frames.frame_problem(frame(data, 640, 480, enc)) == "too_large"  # type: ignore[arg-type]
    # Under the limit, the same lie about the size is a shape mismatch.
    limit = size[0] * size[1]
    assert frames.frame_problem(frame(data, 640, 480, enc), limit) == "shape_mismatch"  # type: ignore[arg-type]


def test_the_bombs_are_real() -> None:
    small = cv2.imdecode(np.frombuffer(jpeg_bomb(), np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    assert small.shape == (1000, 1000) and int(small.min()) == int(small.max()) == 128  # 8000 / 8
    img = cv2.imdecode(np.frombuffer(png_bomb(4000, 4000), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (4000, 4000, 3) and not img.any()  # same construction, a size a test can hold


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "empty"),
        (b"GIF89a" + bytes(40), "undecodable"),  # declared jpeg, is nothing we take
        (png(), "encoding"),  # declared jpeg, is a PNG
        (b"\xff\xd8\xff\xe0\x00\x01", "undecodable"),  # segment length < 2
        (b"\xff\xd8\xff\xe0\x01\x00abc", "undecodable"),  # ends inside a segment
        (b"\xff\xd8\xff\xda\x00\x08" + bytes(100), "undecodable"),  # scan before the frame header
        (jpeg()[:120], "undecodable"),  # cut before the SOF
        (b"\xff\xd8" + app_segment(0xE0, b"") * 300_000 + jpeg()[2:], "undecodable"),  # endless segments
        (jpeg()[:-2] + b"\xff\xda\x00\x08\x01\x01\x00\x00\x3f\x00" * 150 + b"\xff\xd9", "too_many_scans"),
        (jpeg(32, 48), "shape_mismatch"),
    ],
)
def test_bad_jpeg_frames_name_their_reason(data: bytes, reason: str) -> None:
    assert frames.frame_problem(frame(data)) == reason  # the cheap check, no pixel decoded
    with pytest.raises(FrameError) as e:
        frames.decode_frame(frame(data))
    assert e.value.reason == reason


def test_a_broken_body_behind_a_good_header_is_the_decoders_verdict() -> None:
    cut = jpeg()[:400]  # SOF present, Huffman tables and scan missing
    assert frames.frame_problem(frame(cut)) == ""
    with pytest.raises(FrameError) as e:
        frames.decode_frame(frame(cut))
    assert e.value.reason == "undecodable"


def test_png_header_faults() -> None:
    good = png()
    bad_crc = good[:29] + bytes(4) + good[33:]
    assert frames.frame_problem(frame(bad_crc, encoding="png")) == "undecodable"
    zero = good[:16] + struct.pack(">II", 0, 48) + good[24:29]
    zero += struct.pack(">I", zlib.crc32(zero[12:29])) + good[33:]
    assert frames.frame_problem(frame(zero, encoding="png")) == "undecodable"
    assert frames.frame_problem(frame(good[:20], encoding="png")) == "undecodable"
    assert frames.frame_problem(frame(jpeg(), encoding="png")) == "encoding"


def test_raw_frames_are_checked_by_byte_count_and_limit() -> None:
    img = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    bgr = frame(frames.encode_image(img, "bgr8"), encoding="bgr8")
    assert np.array_equal(frames.decode_frame(bgr), img)
    mono = frame(frames.encode_image(img, "mono8"), encoding="mono8")
    assert frames.decode_frame(mono).shape == (48, 64, 3)
    assert frames.frame_problem(frame(bytes(10), encoding="bgr8")) == "shape_mismatch"
    assert frames.frame_problem(frame(bytes(64 * 48 * 3), encoding="bgr8"), max_pixels=100) == "too_large"
    assert frames.frame_problem(frame(b"", encoding="mono8")) == "empty"


def test_round_trips_and_jpeg_passthrough() -> None:
    img = np.random.default_rng(2).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    for enc in ("png", "bgr8"):
        f = frame(frames.encode_image(img, enc), encoding=enc)  # type: ignore[arg-type]
        assert np.array_equal(frames.decode_frame(f), img)  # lossless
        assert frames.image_size(frames.frame_to_jpeg(f)) == (64, 48)
    data = good_jpeg(64, 48)
    e = EnhancedFrame(seq=1, width=64, height=48, data=data)
    assert frames.frame_to_jpeg(e) == data  # a JPEG frame goes on as it is
    assert frames.image_size(frames.snapshot(e, 16, 12, 40)) == (16, 12)
    with pytest.raises(FrameError) as err:
        frames.encode_image(np.zeros((4, 4), np.uint8), "bgr8")
    assert err.value.reason == "encode_failed"


def test_data_urls() -> None:
    for data, mime in ((jpeg(), "image/jpeg"), (png(), "image/png")):
        url = frames.data_url(data)
        assert url.startswith(f"data:{mime};base64,") and frames.decode_data_url(url) == data
    with pytest.raises(FrameError, match="not_data_url"):
        frames.decode_data_url("http://example.com/a.jpg")
    with pytest.raises(FrameError, match="not_base64"):
        frames.decode_data_url("data:image/jpeg;base64,!!!")
    bomb = frames.decode_data_url("data:image/png;base64," + base64.b64encode(png_bomb()).decode())
    with pytest.raises(FrameError, match="too_large"):
        frames.check_image(bomb)
    assert frames.check_image(jpeg()) == (64, 48)


def test_every_reason_is_listed() -> None:
    assert frames.LIMIT_REASONS <= set(frames.REASONS)
    assert len(set(frames.REASONS)) == len(frames.REASONS)
