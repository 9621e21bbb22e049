"""Decompression bombs of issue 21, built in milliseconds without ever holding their pixels.

Both are real images: a decoder that trusts them decodes width x height pixels. `bench_frames`
checks that (`--unguarded`), the tests use them against the services.
"""

from __future__ import annotations

import functools
import struct
import zlib

import cv2
import numpy as np


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


@functools.cache
def png_bomb(width: int = 16000, height: int = 16000) -> bytes:
    """A black RGB PNG of width x height (16000 x 16000: 0.75 MB of file, 768 MB of pixels)."""
    row = 1 + 3 * width  # filter byte + pixels, all zero
    rows_per_block = 16  # 0.77 MB of zeros at a time: building it never holds more than the file's size
    # A raw deflate block compressed from a fresh state refers to nothing before it and ends on a
    # full flush (byte aligned), so one block can be repeated to make the whole stream.
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = c.compress(bytes(row * rows_per_block)) + c.flush(zlib.Z_FULL_FLUSH)
    full, rest = divmod(height, rows_per_block)
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    tail = c.compress(bytes(row * rest)) + c.flush(zlib.Z_FINISH)
    n = row * height
    adler = ((n % 65521) << 16) | 1  # Adler-32 of n zero bytes
    idat = b"\x78\xda" + block * full + tail + struct.pack(">I", adler)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB, not interlaced
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", idat)
        + _png_chunk(b"IEND", b"")
    )


@functools.cache
def jpeg_bomb(width: int = 8000, height: int = 8000) -> bytes:
    """A mid-grey baseline JPEG of width x height (8000 x 8000: 0.75 MB of file, 192 MB as BGR).

    The header (quantisation and standard Huffman tables) is OpenCV's for an 8x8 grey image, with
    the frame size changed; every 8x8 block of value 128 codes as DC difference 0 ('00') and
    end-of-block ('1010'), so four blocks are the three bytes 28 A2 8A.
    """
    if width % 8 or height % 8 or (width * height // 64) % 4:
        raise ValueError("width and height must be multiples of 8, and the block count of 4")
    ok, buf = cv2.imencode(".jpg", np.full((8, 8), 128, np.uint8), [cv2.IMWRITE_JPEG_OPTIMIZE, 0])
    assert ok
    small = buf.tobytes()
    sos = small.index(b"\xff\xda")
    head = bytearray(small[: sos + 2 + int.from_bytes(small[sos + 2 : sos + 4], "big")])
    sof = head.index(b"\xff\xc0")
    head[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(head) + b"\x28\xa2\x8a" * (width * height // 256) + b"\xff\xd9"


def good_jpeg(width: int = 640, height: int = 480, seed: int = 0) -> bytes:
    """A noisy JPEG of the camera's size: what a real frame costs to decode."""
    noise = np.random.default_rng(seed).integers(0, 255, (height, width, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", cv2.GaussianBlur(noise, (0, 0), 2.0), [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return buf.tobytes()
