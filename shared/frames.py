"""The one frame codec: camera frames (CameraFrame, EnhancedFrame) and data-URL images, both ways.

Every decode first reads the image's real size from its encoded header (JPEG SOF, PNG IHDR) and
refuses, before a single pixel is decoded, an image over `max_pixels` or unlike the frame's declared
width x height: a 1 MB file cannot inflate into a gigabyte (a decompression bomb), and a decoded
image is at most `max_pixels` x 3 bytes. Errors are one type, `FrameError`, whose
`reason` is the label every service counts its rejections under (`REASONS`).

The header parsers are our own, not Pillow's lazy `Image.open` (which also reads only the header):
Pillow walks a JPEG's segments in Python without a bound (a 1.2 MB JPEG of 300,000 empty APP
segments took it 0.69 s to open here), where ours gives up after `MAX_JPEG_SEGMENTS`; OpenCV 5 has
no header-only read (`imdecode`, `imdecodeWithMetadata`, `imdecodemulti` all decode the pixels).
"""

from __future__ import annotations

import base64
import binascii
import re
import zlib
from typing import Literal, get_args

import cv2
import numpy as np

from shared.messages import CameraFrame, EnhancedFrame, ImageEncoding

Frame = CameraFrame | EnhancedFrame
Compressed = Literal["jpeg", "png"]

# 4096 x 4096 = 16.8 MP: at most 48 MiB as BGR. Larger than any camera frame the stack makes (640 x 480).
DEFAULT_MAX_PIXELS = 4096 * 4096
MAX_JPEG_SEGMENTS = 64  # before the frame header; real files have under 20 (APPn, DQT, DHT, ...)
# A progressive encoder writes ~10 scans; thousands of tiny ones are a CPU bomb for a progressive
# decoder (libjpeg-turbo's djpeg has -maxscans against it).
MAX_JPEG_SCANS = 100

Reason = Literal[
    "empty",  # no bytes
    "encoding",  # the bytes are another format than the declared one, or no image format we take
    "undecodable",  # a broken header or body
    "too_large",  # more pixels than allowed (declared or real)
    "shape_mismatch",  # the real size (header or raw byte count) is not the declared one
    "too_many_scans",  # a JPEG with more scans than MAX_JPEG_SCANS
    "encode_failed",
    "not_data_url",
    "not_base64",
]
REASONS: tuple[Reason, ...] = get_args(Reason)
# Well-formed images over a limit (refused as a request), as against broken ones.
LIMIT_REASONS: frozenset[Reason] = frozenset({"too_large", "too_many_scans"})

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIME: dict[Compressed, str] = {"jpeg": "image/jpeg", "png": "image/png"}
# OpenCV would otherwise rotate by the EXIF orientation, and the size would not be the header's.
_IMREAD = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
# Start-of-frame markers (C4 DHT, C8 JPG and CC DAC are not frames).
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
_FILL = re.compile(rb"\xff+")


class FrameError(ValueError):
    """An image or frame that cannot be used; `reason` (one of REASONS) labels the rejection metric."""

    def __init__(self, reason: Reason, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason: Reason = reason
        self.detail = detail


# --- headers ---------------------------------------------------------------------------------------


def sniff(data: bytes) -> Compressed | None:
    """The format the bytes are in, from their magic number (not from what anyone says they are)."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == PNG_MAGIC:
        return "png"
    return None


def _jpeg_header(data: bytes) -> tuple[int, int, int]:
    """(width, height, offset of the SOF segment) from the first start-of-frame, as libjpeg reads it."""
    n = len(data)
    i = 2
    for _ in range(MAX_JPEG_SEGMENTS):
        if i >= n or data[i] != 0xFF:
            raise FrameError("undecodable", f"JPEG: no marker at byte {i}")
        m = _FILL.match(data, i)
        i = m.end() if m else i  # any number of 0xFF fill bytes may precede a marker
        if i >= n:
            break
        marker = data[i]
        i += 1
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            continue  # standalone markers: no length
        if marker in (0xD8, 0xD9, 0xDA):
            raise FrameError("undecodable", f"JPEG: marker {marker:02X} before the frame header")
        if i + 2 > n:
            break
        length = int.from_bytes(data[i : i + 2], "big")
        if length < 2:
            raise FrameError("undecodable", f"JPEG: segment length {length} at byte {i}")
        if marker in _SOF:
            if length < 8 or i + 7 > n:
                break
            h = int.from_bytes(data[i + 3 : i + 5], "big")
            w = int.from_bytes(data[i + 5 : i + 7], "big")
            if w == 0 or h == 0:
                raise FrameError("undecodable", f"JPEG: frame header says {w}x{h}")
            return w, h, i
        i += length
    else:
        raise FrameError("undecodable", f"JPEG: no frame header within {MAX_JPEG_SEGMENTS} segments")
    raise FrameError("undecodable", f"JPEG: ends before its frame header ({n} bytes)")


def _png_header(data: bytes) -> tuple[int, int]:
    """(width, height) from the IHDR chunk, which a PNG must start with, CRC checked as libpng does."""
    if len(data) < 33 or data[8:16] != b"\x00\x00\x00\x0dIHDR":
        raise FrameError("undecodable", "PNG: no IHDR chunk first")
    if zlib.crc32(data[12:29]) != int.from_bytes(data[29:33], "big"):
        raise FrameError("undecodable", "PNG: IHDR CRC mismatch")
    w = int.from_bytes(data[16:20], "big")
    h = int.from_bytes(data[20:24], "big")
    if w == 0 or h == 0 or w >= 2**31 or h >= 2**31:
        raise FrameError("undecodable", f"PNG: IHDR says {w}x{h}")
    return w, h


def image_size(data: bytes) -> tuple[int, int]:
    """(width, height) read from a JPEG's or PNG's header, without decoding any pixel."""
    fmt = sniff(data)
    if fmt == "jpeg":
        w, h, _ = _jpeg_header(data)
        return w, h
    if fmt == "png":
        return _png_header(data)
    raise FrameError("encoding", f"{len(data)} bytes are neither JPEG nor PNG")


def check_image(
    data: bytes,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    *,
    encoding: Compressed | None = None,
    size: tuple[int, int] | None = None,
) -> tuple[int, int]:
    """The real (width, height) of JPEG/PNG bytes, checked before any decode; FrameError otherwise.

    `encoding` and `size` (width, height) are what the sender declared, if anything.
    """
    if not data:
        raise FrameError("empty", "no image bytes")
    fmt = sniff(data)
    if fmt is None:
        raise FrameError(
            "undecodable" if encoding else "encoding", f"{len(data)} bytes are neither JPEG nor PNG"
        )
    if encoding is not None and fmt != encoding:
        raise FrameError("encoding", f"declared {encoding}, the bytes are {fmt}")
    sof = 0
    if fmt == "jpeg":
        w, h, sof = _jpeg_header(data)
    else:
        w, h = _png_header(data)
    declared = "" if size is None else f" (declared {size[0]}x{size[1]})"
    if w * h > max_pixels:
        raise FrameError("too_large", f"the {fmt} header says {w}x{h}, over {max_pixels} pixels{declared}")
    if size is not None and (w, h) != size:
        raise FrameError("shape_mismatch", f"the {fmt} header says {w}x{h}{declared}")
    # SOS markers cannot occur in entropy-coded data (0xFF is stuffed there), so this counts scans.
    if fmt == "jpeg" and (scans := data.count(b"\xff\xda", sof)) > MAX_JPEG_SCANS:
        raise FrameError("too_many_scans", f"{scans} scans, over {MAX_JPEG_SCANS}")
    return w, h


def _check_raw(frame: Frame) -> None:
    """A raw (bgr8/mono8) frame's byte count must be its declared size."""
    channels = 3 if frame.encoding == "bgr8" else 1
    if len(frame.data) != frame.width * frame.height * channels:
        raise FrameError(
            "shape_mismatch", f"{len(frame.data)} bytes for {frame.encoding} {frame.width}x{frame.height}"
        )


def check_frame(frame: Frame, max_pixels: int = DEFAULT_MAX_PIXELS) -> None:
    """The cheap check (headers and byte counts, no pixel decoded) that a frame can be decoded safely."""
    if not frame.data:
        raise FrameError("empty", "no image bytes")
    if frame.width * frame.height > max_pixels:
        raise FrameError("too_large", f"declared {frame.width}x{frame.height}, over {max_pixels} pixels")
    if frame.encoding in ("jpeg", "png"):
        check_image(frame.data, max_pixels, encoding=frame.encoding, size=(frame.width, frame.height))
    elif frame.encoding in ("bgr8", "mono8"):
        _check_raw(frame)
    else:
        raise FrameError("encoding", str(frame.encoding))


def frame_problem(frame: Frame, max_pixels: int = DEFAULT_MAX_PIXELS) -> str:
    """`check_frame` as a value: '' when the frame looks decodable, else the rejection reason."""
    try:
        check_frame(frame, max_pixels)
    except FrameError as e:
        return e.reason
    return ""


# --- decode ------------------------------------------------------------------------------------------


def _imdecode(data: bytes, w: int, h: int) -> np.ndarray:
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), _IMREAD)
    except cv2.error as e:
        raise FrameError("undecodable", str(e)[:200]) from None
    if img is None or img.size == 0:
        raise FrameError("undecodable", f"{len(data)} bytes do not decode")
    if img.shape[:2] != (h, w):  # the decoder read another size than the header we checked
        raise FrameError("shape_mismatch", f"decoded {img.shape[1]}x{img.shape[0]}, header {w}x{h}")
    return img


def decode_image(data: bytes, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """HxWx3 uint8 BGR of JPEG/PNG bytes that declare nothing (a data URL, a snapshot); FrameError."""
    w, h = check_image(data, max_pixels)
    return _imdecode(data, w, h)


def decode_frame(frame: Frame, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """HxWx3 uint8 BGR of a frame, checked against its declared size before decoding; FrameError."""
    check_frame(frame, max_pixels)
    w, h = frame.width, frame.height
    if frame.encoding in ("jpeg", "png"):
        return _imdecode(frame.data, w, h)
    buf = np.frombuffer(frame.data, np.uint8)
    if frame.encoding == "bgr8":
        return buf.reshape(h, w, 3)
    return cv2.cvtColor(buf.reshape(h, w), cv2.COLOR_GRAY2BGR)


# --- encode ------------------------------------------------------------------------------------------


def encode_jpeg(img: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise FrameError("encode_failed", f"JPEG of a {img.shape} image")
    return bytes(buf.tobytes())


def encode_image(img: np.ndarray, encoding: ImageEncoding, jpeg_quality: int = 85) -> bytes:
    """BGR (or grey) uint8 -> the bytes of a frame in `encoding`."""
    if encoding == "jpeg":
        return encode_jpeg(img, jpeg_quality)
    if encoding == "png":
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise FrameError("encode_failed", f"PNG of a {img.shape} image")
        return bytes(buf.tobytes())
    if encoding == "bgr8":
        if img.ndim != 3 or img.shape[2] != 3:
            raise FrameError("encode_failed", f"bgr8 needs an HxWx3 image, not {img.shape}")
        return np.ascontiguousarray(img, np.uint8).tobytes()
    if encoding == "mono8":
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        return np.ascontiguousarray(grey, np.uint8).tobytes()
    raise FrameError("encoding", str(encoding))


def frame_to_jpeg(frame: Frame, quality: int = 90, max_pixels: int = DEFAULT_MAX_PIXELS) -> bytes:
    """JPEG bytes of a frame (a JPEG frame is passed on as it is, after a full decode check)."""
    img = decode_frame(frame, max_pixels)
    return bytes(frame.data) if frame.encoding == "jpeg" else encode_jpeg(img, quality)


def snapshot(
    frame: Frame, width: int, height: int, quality: int, max_pixels: int = DEFAULT_MAX_PIXELS
) -> bytes:
    """A small JPEG of the frame, resized to width x height (for a plan request over an acoustic link)."""
    img = cv2.resize(decode_frame(frame, max_pixels), (width, height), interpolation=cv2.INTER_AREA)
    return encode_jpeg(img, quality)


# --- data URLs (OpenAI-compatible chat APIs) ----------------------------------------------------------


def data_url(data: bytes) -> str:
    """A base64 data URL for JPEG or PNG bytes; the MIME type comes from the bytes."""
    return f"data:{MIME[sniff(data) or 'jpeg']};base64,{base64.b64encode(data).decode('ascii')}"


def decode_data_url(url: str) -> bytes:
    """The bytes of a base64 data URL (not yet checked as an image: see `check_image`)."""
    head, sep, body = url.partition(",")
    if not sep or not head.startswith("data:") or not head.endswith(";base64"):
        raise FrameError("not_data_url", "only base64 data URLs are accepted")
    try:
        return base64.b64decode(body, validate=True)
    except (binascii.Error, ValueError):
        raise FrameError("not_base64", "the image is not valid base64") from None
