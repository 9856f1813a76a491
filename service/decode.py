"""Encoded image bytes -> an RGB array, with limits checked before any pixel is decoded.

Accepted: JPEG (EXIF orientation applied) and PNG (8 or 16 bit; grey, grey+alpha, RGB, RGBA).
The format is recognised from the bytes, not from a declared content type. Image size is read
from the header first, so an oversized image is refused without decoding it. Alpha is composited
over black, the colour the patch cutter uses outside the image. Output: ``(H, W, 3)`` uint8 RGB.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from service.errors import (
    EmptyImageError,
    ImageTooLargeError,
    NotAnImageError,
    TruncatedImageError,
    UnsupportedImageTypeError,
)

ImageFormat = Literal["jpeg", "png"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"IEND\xaeB`\x82"
JPEG_SOI = b"\xff\xd8\xff"
JPEG_EOI = b"\xff\xd9"
JPEG_SOS = 0xDA
# SOF0..SOF15 carry the frame size; C4 (DHT), C8 (JPG) and CC (DAC) share the range but do not.
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
JPEG_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01}
OTHER_IMAGE_SIGNATURES: dict[str, tuple[bytes, ...]] = {
    "gif": (b"GIF87a", b"GIF89a"),
    "bmp": (b"BM",),
    "tiff": (b"II*\x00", b"MM\x00*"),
    "webp": (b"RIFF",),
    "jpeg2000": (b"\x00\x00\x00\x0cjP  ",),
    "ico": (b"\x00\x00\x01\x00",),
    "pnm": (b"P1", b"P2", b"P3", b"P4", b"P5", b"P6"),
}


@dataclass(frozen=True)
class ImageLimits:
    """Largest accepted encoded size ``max_bytes`` and decoded size ``max_pixels`` (width x height)."""

    max_bytes: int = 20 * 1024 * 1024
    max_pixels: int = 4096 * 4096


def sniff_format(data: bytes) -> ImageFormat:
    """``"jpeg"`` or ``"png"`` from the leading bytes; typed errors for anything else."""
    if data.startswith(JPEG_SOI):
        return "jpeg"
    if data.startswith(PNG_SIGNATURE):
        return "png"
    for name, signatures in OTHER_IMAGE_SIGNATURES.items():
        if any(data.startswith(s) for s in signatures) and (name != "webp" or data[8:12] == b"WEBP"):
            raise UnsupportedImageTypeError(f"{name} images are not supported; send JPEG or PNG", format=name)
    raise NotAnImageError("the data is not a JPEG or PNG image")


def png_size(data: bytes) -> tuple[int, int]:
    """``(width, height)`` from a PNG's IHDR chunk."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise TruncatedImageError("the PNG ends before its header")
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def jpeg_size_and_scan_start(data: bytes) -> tuple[int, int, int]:
    """``(width, height, offset of the first scan)`` from a JPEG's markers."""
    pos, size = 2, None
    while True:
        while pos < len(data) and data[pos] == 0xFF and pos + 1 < len(data) and data[pos + 1] == 0xFF:
            pos += 1
        if pos + 4 > len(data):
            raise TruncatedImageError("the JPEG ends before its first scan")
        if data[pos] != 0xFF:
            raise NotAnImageError(f"invalid JPEG marker at byte {pos}")
        marker = data[pos + 1]
        if marker in JPEG_STANDALONE:
            pos += 2
            continue
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        if marker in JPEG_SOF:
            if pos + 9 > len(data):
                raise TruncatedImageError("the JPEG ends inside its frame header")
            height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
            size = (int(width), int(height))
        if marker == JPEG_SOS:
            if size is None:
                raise NotAnImageError("the JPEG has no frame header before its scan")
            return size[0], size[1], pos
        pos += 2 + length


def check_pixels(width: int, height: int, limits: ImageLimits) -> None:
    if width <= 0 or height <= 0:
        raise NotAnImageError(f"the image header says {width}x{height} pixels")
    if width * height > limits.max_pixels:
        raise ImageTooLargeError(
            f"the image has {width}x{height} pixels, more than the limit of {limits.max_pixels}",
            width=width,
            height=height,
            max_pixels=limits.max_pixels,
        )


def to_rgb(decoded: NDArray[np.generic]) -> NDArray[np.uint8]:
    """OpenCV's decoded array (grey, BGR or BGRA; 8 or 16 bit) -> ``(H, W, 3)`` uint8 RGB, alpha over black."""
    img = decoded
    if img.dtype == np.uint16:
        img = (img.astype(np.uint32) * 255 + 32767) // 65535
    img = img.astype(np.uint8)
    if img.ndim == 2:
        return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    channels = img.shape[2]
    if channels == 1:
        return np.ascontiguousarray(np.repeat(img, 3, axis=2))
    if channels == 2:
        grey, alpha = img[:, :, 0:1].astype(np.uint16), img[:, :, 1:2].astype(np.uint16)
        return np.repeat(((grey * alpha + 127) // 255).astype(np.uint8), 3, axis=2)
    if channels == 4:
        bgr, alpha = img[:, :, :3].astype(np.uint16), img[:, :, 3:4].astype(np.uint16)
        img = ((bgr * alpha + 127) // 255).astype(np.uint8)
    return np.ascontiguousarray(img[:, :, 2::-1])


@dataclass(frozen=True)
class ImageHeader:
    """What an encoded image's header says: its format and size (width x height, px)."""

    format: ImageFormat
    width: int
    height: int


def probe_image(data: bytes, limits: ImageLimits | None = None) -> ImageHeader:
    """The format and size of encoded JPEG/PNG ``data``, checked against ``limits``, without decoding a pixel.

    Raises the errors of :func:`decode_image` for everything its header and framing show.
    """
    lim = limits or ImageLimits()
    if not data:
        raise EmptyImageError("the image is empty")
    if len(data) > lim.max_bytes:
        raise ImageTooLargeError(
            f"the image has {len(data)} bytes, more than the limit of {lim.max_bytes}",
            bytes=len(data),
            max_bytes=lim.max_bytes,
        )
    fmt = sniff_format(data)
    if fmt == "png":
        width, height = png_size(data)
        check_pixels(width, height, lim)
        if data.rfind(PNG_IEND) < 0:
            raise TruncatedImageError("the PNG is truncated (no IEND chunk)")
    else:
        width, height, scan = jpeg_size_and_scan_start(data)
        check_pixels(width, height, lim)
        if data.rfind(JPEG_EOI) <= scan:
            raise TruncatedImageError("the JPEG is truncated (no end-of-image marker after its scan)")
    return ImageHeader(fmt, width, height)


def decode_image(data: bytes, limits: ImageLimits | None = None) -> NDArray[np.uint8]:
    """Encoded JPEG/PNG ``data`` -> ``(H, W, 3)`` uint8 RGB.

    Raises :class:`EmptyImageError`, :class:`NotAnImageError`, :class:`TruncatedImageError` (400),
    :class:`ImageTooLargeError` (413) or :class:`UnsupportedImageTypeError` (415).
    """
    header = probe_image(data, limits)
    flags = cv2.IMREAD_UNCHANGED if header.format == "png" else cv2.IMREAD_COLOR  # JPEG: applies EXIF orientation
    decoded = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    if decoded is None or decoded.size == 0:
        raise NotAnImageError(f"the {header.format.upper()} data is corrupt and cannot be decoded")
    return to_rgb(decoded)
