"""Reading request bodies as they stream in: counted against the limits chunk by chunk, held in memory only.

A body is refused (413, and the connection closed: the rest is never read) at the chunk that takes it past its
limit, whether or not it declared a ``Content-Length``, and nothing is written to disk. Every byte held counts
against the process's :class:`BodyBudget` until the request ends, so uploads in flight cannot take the memory past
``max_buffered_body_bytes`` (503 ``overloaded`` beyond).

Multipart bodies are parsed incrementally (``python-multipart``'s push parser): the file field ``image`` up to the
image limit, at most :data:`MAX_PARTS` parts, text fields up to :data:`MAX_FIELD_BYTES` each, part headers bounded.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from fastapi import Request
from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

from service.errors import BadInputError, BodyTooLargeError, InvalidFieldError, OverloadedError

MAX_PARTS = 16
MAX_FIELD_BYTES = 4096
MAX_PART_HEADERS = 8
MAX_PART_HEADER_BYTES = 4096
IMAGE_FIELD = "image"


class BodyBudget:
    """Bytes of request bodies held in memory at once, over all the requests of a process."""

    def __init__(self, max_bytes: int, retry_after_s: int = 1) -> None:
        self.max_bytes = max_bytes
        self.retry_after_s = retry_after_s
        self.held = 0

    @contextmanager
    def account(self) -> Iterator[BodyHold]:
        """A request's share of the budget, returned when the block ends."""
        hold = BodyHold(self)
        try:
            yield hold
        finally:
            self.held -= hold.bytes


@dataclass(eq=False)
class BodyHold:
    """The bytes one request holds."""

    budget: BodyBudget
    bytes: int = 0

    def add(self, n: int) -> None:
        """Hold ``n`` more bytes; :class:`OverloadedError` (503) when the process holds too many already."""
        b = self.budget
        if b.held + n > b.max_bytes:
            raise OverloadedError(
                "the service is holding too many request bodies; retry later",
                retry_after_s=b.retry_after_s,
                reason="body_memory",
            )
        b.held += n
        self.bytes += n


def too_large(size: int, limit: int) -> BodyTooLargeError:
    return BodyTooLargeError(f"the request body has {size} bytes, more than the limit of {limit}", max_bytes=limit)


async def read_body(request: Request, limit: int, hold: BodyHold) -> bytes:
    """The whole body, refused (413) at the chunk that takes it past ``limit`` bytes."""
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise too_large(size, limit)
        hold.add(len(chunk))
        chunks.append(chunk)
    return b"".join(chunks)


@dataclass(eq=False)
class _Part:
    name: str = ""
    is_file: bool = False
    data: bytearray = field(default_factory=bytearray)


@dataclass(frozen=True)
class Form:
    """A parsed multipart body: the image file's bytes and the text fields."""

    image: bytes
    fields: dict[str, str]


class _FormReader:
    """The push parser's callbacks, building a :class:`Form` within the limits."""

    def __init__(self, max_image_bytes: int) -> None:
        self.max_image_bytes = max_image_bytes
        self.parts: list[_Part] = []
        self.part = _Part()
        self.header_name = bytearray()
        self.header_value = bytearray()
        self.disposition = b""
        self.ended = False

    def on_part_begin(self) -> None:
        if len(self.parts) >= MAX_PARTS:
            raise InvalidFieldError(f"the form has more than {MAX_PARTS} parts")
        self.part = _Part()
        self.disposition = b""

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self.header_name += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self.header_value += data[start:end]

    def on_header_end(self) -> None:
        if bytes(self.header_name).lower() == b"content-disposition":
            self.disposition = bytes(self.header_value)
        self.header_name.clear()
        self.header_value.clear()

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self.disposition)
        raw_name = options.get(b"name")
        if raw_name is None:
            raise BadInputError("a multipart part has no name in its Content-Disposition header")
        self.part.name = decode_text(bytes(raw_name), "a part's name")
        self.part.is_file = b"filename" in options

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        part = self.part
        limit = self.max_image_bytes if part.is_file else MAX_FIELD_BYTES
        if len(part.data) + (end - start) > limit:
            if part.is_file:
                raise BodyTooLargeError(
                    f"the image is larger than the limit of {limit} bytes", max_bytes=limit, field=part.name
                )
            raise InvalidFieldError(f"the field {part.name!r} has more than {limit} bytes", field=part.name)
        part.data += data[start:end]

    def on_part_end(self) -> None:
        self.parts.append(self.part)

    def on_end(self) -> None:
        self.ended = True

    def form(self) -> Form:
        if not self.ended:
            raise BadInputError("the multipart body ends before its closing boundary")
        image: bytes | None = None
        fields: dict[str, str] = {}
        for part in self.parts:
            if part.name == IMAGE_FIELD:
                if not part.is_file:
                    raise InvalidFieldError("the multipart field 'image' must be a file, not text", field="image")
                if image is not None:
                    raise InvalidFieldError("the multipart field 'image' is given twice", field="image")
                image = bytes(part.data)
                continue
            if part.is_file:
                raise InvalidFieldError(f"the multipart field {part.name!r} must be text, not a file", field=part.name)
            if part.name in fields:
                raise InvalidFieldError(f"the multipart field {part.name!r} is given twice", field=part.name)
            fields[part.name] = decode_text(bytes(part.data), f"the field {part.name!r}")
        if image is None:
            raise InvalidFieldError("the multipart field 'image' (a JPEG or PNG file) is required", field="image")
        return Form(image=image, fields=fields)


def decode_text(data: bytes, what: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidFieldError(f"{what} is not UTF-8 text") from exc


def boundary_of(content_type: str) -> bytes:
    """The boundary parameter of a multipart ``Content-Type``; 400 without one."""
    _, params = parse_options_header(content_type)
    boundary = params.get(b"boundary")
    if not boundary or len(boundary) > 200:
        raise BadInputError("the multipart Content-Type has no valid boundary")
    return bytes(boundary)


async def read_form(request: Request, body_limit: int, max_image_bytes: int, hold: BodyHold) -> Form:
    """The multipart body of ``request``, parsed while it streams (module docstring)."""
    reader = _FormReader(max_image_bytes)
    parser = MultipartParser(
        boundary_of(request.headers.get("content-type", "")),
        {
            "on_part_begin": reader.on_part_begin,
            "on_part_data": reader.on_part_data,
            "on_part_end": reader.on_part_end,
            "on_header_field": reader.on_header_field,
            "on_header_value": reader.on_header_value,
            "on_header_end": reader.on_header_end,
            "on_headers_finished": reader.on_headers_finished,
            "on_end": reader.on_end,
        },
        max_header_count=MAX_PART_HEADERS,
        max_header_size=MAX_PART_HEADER_BYTES,
    )
    size = 0
    try:
        async for chunk in request.stream():
            size += len(chunk)
            if size > body_limit:
                raise too_large(size, body_limit)
            hold.add(len(chunk))
            parser.write(chunk)
        parser.finalize()
    except MultipartParseError as exc:
        raise BadInputError(f"the multipart body is malformed: {exc}") from exc
    return reader.form()
