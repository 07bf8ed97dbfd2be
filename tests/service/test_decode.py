"""Frame decoding: base64, PNG, JPEG, raw; size and mode checked before any pixel is decoded."""

from __future__ import annotations

import base64
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from sncm.errors import InvalidInputError
from sncm.frame import FRAME_NBYTES, FRAME_SHAPE
from sncm.service.decode import decode_base64, decode_frame, media_type_format, sniff_format

from .conftest import jpeg_bytes, png_bytes


def _frame(seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, FRAME_SHAPE, dtype=np.uint8)


def png_bomb(width: int, height: int, rows: int | None = None) -> bytes:
    """A greyscale PNG of zeros: tiny on the wire, ``width * height`` bytes once decoded.

    ``rows`` < ``height`` writes only that many rows of pixel data (a header that lies).
    """

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    comp = zlib.compressobj(9)
    row = b"\x00" * (width + 1)  # filter byte + pixels
    idat = b"".join(comp.compress(row) for _ in range(height if rows is None else rows)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_raw_png_and_jpeg_decode_to_the_frame():
    f = _frame()
    assert np.array_equal(decode_frame(f.tobytes()), f)
    assert np.array_equal(decode_frame(png_bytes(f)), f)  # lossless
    j = decode_frame(jpeg_bytes(f, quality=95))
    assert j.shape == FRAME_SHAPE and j.dtype == np.uint8
    ref = np.asarray(Image.open(__import__("io").BytesIO(jpeg_bytes(f, quality=95))).convert("RGB"))
    assert np.array_equal(j, ref)  # the same pixels Pillow gives any client


def test_sniffing_and_explicit_formats():
    f = _frame(1)
    assert sniff_format(png_bytes(f)) == "png"
    assert sniff_format(jpeg_bytes(f)) == "jpeg"
    assert sniff_format(f.tobytes()) == "raw"
    with pytest.raises(InvalidInputError, match="not a readable PNG"):
        decode_frame(jpeg_bytes(f), "png")
    with pytest.raises(InvalidInputError, match="looks like a PNG"):
        decode_frame(png_bytes(f), "raw")


def test_base64_strict_and_data_urls():
    payload = b"\x01\x02\x03"
    assert decode_base64(base64.b64encode(payload).decode()) == payload
    assert decode_base64("data:image/png;base64," + base64.b64encode(payload).decode()) == payload
    with pytest.raises(InvalidInputError, match=r"frames\.3\.image: invalid base64"):
        decode_base64("not*base64!", where="frames.3.image")
    with pytest.raises(InvalidInputError, match="data: URL"):
        decode_base64("data:image/png,AAAA")


@pytest.mark.parametrize("n", [0, 100, FRAME_NBYTES - 1, FRAME_NBYTES + 3])
def test_raw_of_the_wrong_size_names_the_size(n):
    with pytest.raises(InvalidInputError, match=f"got {n}"):
        decode_frame(b"\x07" * n, "raw")


def test_png_of_the_wrong_size_or_mode():
    small = np.zeros((50, 100, 3), np.uint8)
    with pytest.raises(InvalidInputError, match="100x50"):
        decode_frame(png_bytes(small))
    grey = Image.fromarray(np.zeros((88, 200), np.uint8))
    buf = __import__("io").BytesIO()
    grey.save(buf, format="PNG")
    with pytest.raises(InvalidInputError, match="mode is L"):
        decode_frame(buf.getvalue())


def test_png_bomb_is_refused_before_decoding():
    bomb = png_bomb(6000, 6000)  # 36 MB of pixels in a ~36 kB file
    assert len(bomb) < 100_000
    with pytest.raises(InvalidInputError, match="6000x6000"):
        decode_frame(bomb)
    # a header claiming 10^10 pixels: Pillow itself refuses it at open
    with pytest.raises(InvalidInputError, match="PNG"):
        decode_frame(png_bomb(100_000, 100_000, rows=1))


def test_truncated_png_is_an_input_error():
    data = png_bytes(_frame(2))
    with pytest.raises(InvalidInputError, match="PNG"):
        decode_frame(data[: len(data) // 2])


def test_media_types():
    assert media_type_format("application/octet-stream") == "raw"
    assert media_type_format("image/PNG; charset=binary") == "png"
    assert media_type_format("image/jpeg") == "jpeg"
    assert media_type_format("text/plain") is None
    assert media_type_format(None) is None
