"""service.routes.inputs: multipart text fields -> validated options."""

from __future__ import annotations

import pytest

from service.errors import InvalidFieldError
from service.routes.inputs import options_from_form
from service.schemas import Camera, Region


def test_fields_are_parsed() -> None:
    opts = options_from_form(
        {
            "objects": " ape, can ,,",
            "camera": '{"fx": 500, "fy": 501, "cx": 320, "cy": 240}',
            "region": '{"x": 1, "y": 2, "w": 30, "h": 40}',
            "num_patches": "32",
            "seed": "9",
            "max_instances": "2",
        }
    )
    assert opts.objects == ["ape", "can"]
    assert opts.camera == Camera(fx=500, fy=501, cx=320, cy=240)
    assert opts.region == Region(x=1, y=2, w=30, h=40)
    assert (opts.num_patches, opts.seed, opts.max_instances) == (32, 9, 2)


def test_blank_fields_are_absent() -> None:
    opts = options_from_form({"objects": "", "seed": " "})
    assert opts.objects is None
    assert opts.seed is None


@pytest.mark.parametrize(
    "fields",
    [{"camera": "{"}, {"region": "x"}, {"num_patches": "1e3"}, {"unknown": "1"}, {"camera": '{"fx": 1}'}],
)
def test_bad_fields_are_invalid(fields: dict[str, str]) -> None:
    with pytest.raises(InvalidFieldError):
        options_from_form(fields)
