"""Turn what a client sends into frames: base64 text, PNG, JPEG or raw 88x200x3 bytes.

PNG and JPEG go through Pillow, whose ``Image.open`` reads only the header: the declared size is
checked against 200x88 *before* any pixel is decoded, so a small file that claims a huge image (a
decompression bomb) costs nothing. Errors name the field and what was wrong.
"""

from __future__ import annotations

import base64
import binascii
import io
import re
import struct
from typing import Literal

import numpy as np
from PIL import Image, UnidentifiedImageError

from sncm.errors import InvalidInputError
from sncm.frame import FRAME_HEIGHT, FRAME_NBYTES, FRAME_SHAPE, FRAME_WIDTH
from sncm.wire import FORMAT_OF_MEDIA_TYPE, IMAGE_FORMATS, JPEG_SIGNATURE, PNG_SIGNATURE, ImageFormat

PIL_FORMATS = {"png": "PNG", "jpeg": "JPEG"}
# An 88x200 RGB PNG or JPEG never needs more than the raw frame plus container overhead; anything
# larger is refused before a decoder parses its chunks or segments (bounded work per request).
MAX_ENCODED_BYTES = 2 * FRAME_NBYTES
# base64 of the largest accepted frame (4 characters per 3 bytes), plus a data: URL prefix
MAX_BASE64_CHARS = 4 * ((MAX_ENCODED_BYTES + 2) // 3) + 64
# Media types of the binary /act form and the format each one means (the wire contract: sncm.wire).
MEDIA_TYPES: dict[str, ImageFormat] = FORMAT_OF_MEDIA_TYPE


def decode_base64(text: str, where: str = "image") -> bytes:
    """Strict standard base64 (a ``data:...;base64,`` prefix is allowed); errors name ``where``."""
    if not isinstance(text, str):
        raise InvalidInputError(f"must be a base64 string, got {type(text).__name__}", where=where)
    if len(text) > MAX_BASE64_CHARS:
        raise InvalidInputError(
            f"{len(text)} base64 characters; no frame needs more than {MAX_BASE64_CHARS}", where=where
        )
    if text.startswith("data:"):
        head, sep, text = text.partition(",")
        if not sep or not head.endswith(";base64"):
            raise InvalidInputError("a data: URL must be 'data:<type>;base64,<data>'", where=where)
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidInputError(f"invalid base64 ({exc})", where=where) from None


def sniff_format(data: bytes) -> ImageFormat:
    """PNG or JPEG by signature, else raw (which must then be exactly 52800 bytes)."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SIGNATURE):
        return "jpeg"
    return "raw"


def decode_raw(data: bytes, where: str = "image") -> np.ndarray:
    """52800 bytes, row-major HWC RGB, to a (88, 200, 3) uint8 array (a copy the caller owns)."""
    if len(data) != FRAME_NBYTES:
        hint = ""
        if sniff_format(data) != "raw":
            hint = f" (it looks like a {sniff_format(data).upper()}: say so with its format or media type)"
        raise InvalidInputError(
            f"a raw frame is {FRAME_NBYTES} bytes ({FRAME_HEIGHT}x{FRAME_WIDTH}x3 uint8 HWC RGB), got {len(data)}{hint}",
            where=where,
        )
    return np.frombuffer(data, dtype=np.uint8).reshape(FRAME_SHAPE).copy()


def decode_encoded(data: bytes, fmt: Literal["png", "jpeg"], where: str = "image") -> np.ndarray:
    """Decode a PNG or JPEG; its declared size must be 200x88 and its mode RGB, checked before decoding."""
    if len(data) > MAX_ENCODED_BYTES:
        raise InvalidInputError(
            f"a {fmt.upper()} of {len(data)} bytes; a {FRAME_WIDTH}x{FRAME_HEIGHT} frame needs at most "
            f"{MAX_ENCODED_BYTES} (nothing was decoded)",
            where=where,
        )
    try:
        img = Image.open(io.BytesIO(data), formats=[PIL_FORMATS[fmt]])
    except Image.DecompressionBombError as exc:
        raise InvalidInputError(
            f"{fmt.upper()} declares an image far too large: {exc}", where=where
        ) from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError, struct.error) as exc:
        raise InvalidInputError(f"not a readable {fmt.upper()} ({_reason(exc)})", where=where) from None
    with img:
        if img.size != (FRAME_WIDTH, FRAME_HEIGHT):
            raise InvalidInputError(
                f"{fmt.upper()} is {img.size[0]}x{img.size[1]} (WxH), expected {FRAME_WIDTH}x{FRAME_HEIGHT}; "
                "nothing was decoded",
                where=where,
            )
        if img.mode != "RGB":
            raise InvalidInputError(f"{fmt.upper()} mode is {img.mode}, expected RGB", where=where)
        try:
            img.load()
        except (OSError, ValueError, SyntaxError, EOFError, struct.error) as exc:
            raise InvalidInputError(f"corrupt {fmt.upper()} data ({_reason(exc)})", where=where) from None
        arr = np.asarray(img, dtype=np.uint8)
    if arr.shape != FRAME_SHAPE:  # a decoder quirk must not reach the graph
        raise InvalidInputError(f"decoded to shape {arr.shape}, expected {FRAME_SHAPE}", where=where)
    return arr


def _reason(exc: BaseException) -> str:
    """A decoder's complaint, one short line (no object reprs with memory addresses)."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return re.sub(r" at 0x[0-9a-fA-F]+", "", text)[:200]


def decode_frame(data: bytes, fmt: ImageFormat | None = None, where: str = "image") -> np.ndarray:
    """Bytes of a PNG, JPEG or raw frame to (88, 200, 3) uint8; ``fmt=None`` sniffs the signature."""
    fmt = fmt or sniff_format(data)
    if fmt == "raw":
        return decode_raw(data, where)
    if fmt in PIL_FORMATS:
        return decode_encoded(data, fmt, where)
    raise InvalidInputError(
        f"unknown image format {fmt!r}: expected one of {', '.join(IMAGE_FORMATS)}", where=where
    )


def media_type_format(content_type: str | None) -> ImageFormat | None:
    """The image format a binary /act ``Content-Type`` names, or ``None`` when it names none we take."""
    if not content_type:
        return None
    base = content_type.split(";", 1)[0].strip().lower()
    return MEDIA_TYPES.get(base)
