"""service.decode: JPEG/PNG bytes -> RGB arrays, with typed errors for everything else."""

from __future__ import annotations

import io
import struct
import zlib

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from PIL import Image

from service.decode import ImageLimits, decode_image, jpeg_size_and_scan_start, png_size, sniff_format
from service.errors import (
    EmptyImageError,
    ImageTooLargeError,
    NotAnImageError,
    TruncatedImageError,
    UnsupportedImageTypeError,
)


def colourful(h: int = 24, w: int = 32) -> NDArray[np.uint8]:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def encode(image: NDArray[np.generic], ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


def pil_bytes(image: Image.Image, fmt: str, **kwargs: object) -> bytes:
    buf = io.BytesIO()
    image.save(buf, fmt, **kwargs)
    return buf.getvalue()


def test_png_round_trip_is_exact_and_rgb() -> None:
    rgb = colourful()
    out = decode_image(encode(rgb[:, :, ::-1], ".png"))
    assert out.dtype == np.uint8
    assert out.flags.c_contiguous
    np.testing.assert_array_equal(out, rgb)


def test_jpeg_is_rgb_up_to_compression() -> None:
    rgb = np.zeros((32, 48, 3), np.uint8)
    rgb[:, :16] = (255, 0, 0)
    rgb[:, 16:32] = (0, 255, 0)
    rgb[:, 32:] = (0, 0, 255)
    out = decode_image(encode(rgb[:, :, ::-1], ".jpg"))
    assert out.shape == (32, 48, 3)
    assert np.abs(out.astype(int) - rgb.astype(int)).mean() < 8
    assert out[16, 8, 0] > 200
    assert out[16, 40, 2] > 200


def test_jpeg_exif_orientation_is_applied() -> None:
    rgb = np.zeros((20, 40, 3), np.uint8)
    rgb[:, :10] = 255  # a white band on the left
    pil = Image.fromarray(rgb)
    exif = pil.getexif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    out = decode_image(pil_bytes(pil, "JPEG", exif=exif.tobytes(), quality=95))
    assert out.shape == (40, 20, 3)
    assert out[:8].mean() > 200  # the band is now at the top
    assert out[12:].mean() < 30


def test_grey_png_gives_three_equal_channels() -> None:
    grey = np.arange(0, 240, dtype=np.uint8).reshape(12, 20)
    out = decode_image(encode(grey, ".png"))
    assert out.shape == (12, 20, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], grey)


def test_rgba_png_is_composited_over_black() -> None:
    rgba = np.zeros((2, 3, 4), np.uint8)
    rgba[..., :3] = (200, 100, 50)
    rgba[..., 3] = [[255, 0, 128], [255, 255, 0]]
    out = decode_image(pil_bytes(Image.fromarray(rgba, "RGBA"), "PNG"))
    np.testing.assert_array_equal(out[0, 0], (200, 100, 50))
    np.testing.assert_array_equal(out[0, 1], (0, 0, 0))
    np.testing.assert_array_equal(out[0, 2], (100, 50, 25))


def test_grey_alpha_png_is_composited_over_black() -> None:
    la = np.zeros((2, 2, 2), np.uint8)
    la[..., 0] = 200
    la[..., 1] = [[255, 0], [128, 255]]
    out = decode_image(pil_bytes(Image.fromarray(la, "LA"), "PNG"))
    np.testing.assert_array_equal(out[..., 0], [[200, 0], [100, 200]])
    np.testing.assert_array_equal(out[..., 0], out[..., 2])


def test_16_bit_png_is_scaled_to_8_bit() -> None:
    rgb16 = np.zeros((4, 4, 3), np.uint16)
    rgb16[..., 0] = 65535
    rgb16[..., 1] = 257 * 77  # exactly 77 / 255 of full scale
    rgb16[..., 2] = 257 * 77 + 200  # rounds to the nearest 8-bit level
    out = decode_image(encode(rgb16[:, :, ::-1], ".png"))
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out[0, 0], (255, 77, 78))


def test_header_sizes_are_read_without_decoding() -> None:
    rgb = colourful(24, 32)
    assert png_size(encode(rgb, ".png")) == (32, 24)
    w, h, scan = jpeg_size_and_scan_start(encode(rgb, ".jpg"))
    assert (w, h) == (32, 24)
    assert scan > 0


def test_empty_is_an_error() -> None:
    with pytest.raises(EmptyImageError):
        decode_image(b"")


@pytest.mark.parametrize("data", [b"hello world", b'{"image": 1}', b"\x00" * 100])
def test_not_an_image(data: bytes) -> None:
    with pytest.raises(NotAnImageError):
        decode_image(data)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
@pytest.mark.parametrize("keep", [0.1, 0.6, 0.95])
def test_truncated_images_are_errors(ext: str, keep: float) -> None:
    data = encode(colourful(64, 64), ext)
    with pytest.raises(TruncatedImageError):
        decode_image(data[: int(len(data) * keep)])


def test_corrupt_png_with_a_complete_structure_is_not_an_image() -> None:
    data = bytearray(encode(colourful(), ".png"))
    idat = data.index(b"IDAT")
    data[idat + 4 : idat + 40] = b"\x00" * 36  # destroy the compressed stream, keep the chunk layout
    with pytest.raises(NotAnImageError):
        decode_image(bytes(data))


def test_too_many_bytes_is_too_large() -> None:
    data = encode(colourful(), ".png")
    with pytest.raises(ImageTooLargeError) as info:
        decode_image(data, ImageLimits(max_bytes=len(data) - 1))
    assert info.value.status == 413
    assert info.value.details["max_bytes"] == len(data) - 1


def test_too_many_pixels_is_refused_from_the_header() -> None:
    # a PNG that claims 100000 x 100000 pixels: refused before any decoding is attempted
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    with pytest.raises(ImageTooLargeError, match="100000x100000"):
        decode_image(b"\x89PNG\r\n\x1a\n" + chunk)
    with pytest.raises(ImageTooLargeError):
        decode_image(encode(colourful(24, 32), ".jpg"), ImageLimits(max_pixels=24 * 32 - 1))
    assert decode_image(encode(colourful(24, 32), ".jpg"), ImageLimits(max_pixels=24 * 32)).shape == (24, 32, 3)


@pytest.mark.parametrize(("fmt", "name"), [("GIF", "gif"), ("BMP", "bmp"), ("TIFF", "tiff"), ("WEBP", "webp")])
def test_other_image_formats_are_unsupported(fmt: str, name: str) -> None:
    data = pil_bytes(Image.fromarray(colourful()), fmt)
    with pytest.raises(UnsupportedImageTypeError) as info:
        decode_image(data)
    assert info.value.status == 415
    assert info.value.details["format"] == name


def test_sniff_format() -> None:
    assert sniff_format(encode(colourful(), ".png")) == "png"
    assert sniff_format(encode(colourful(), ".jpg")) == "jpeg"
    with pytest.raises(NotAnImageError):
        sniff_format(b"RIFF0000WAVEfmt ")  # a RIFF file that is not WebP
