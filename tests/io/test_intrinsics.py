"""Intrinsics named on a command line: presets, numbers and JSON files, checked against
the numbers written into the files by hand."""

import json

import pytest

from catpose.errors import CorruptFileError, InputError, MissingFileError
from catpose.geometry import Intrinsics
from catpose.io.intrinsics import intrinsics_argument, read_intrinsics

NUMBERS = {"fx": 295.5, "fy": 295.1, "cx": 160.3, "cy": 121.1, "width": 320, "height": 240}
EXPECTED = Intrinsics(295.5, 295.1, 160.3, 121.1, 320, 240)


def _write(path, data) -> str:
    path.write_text(json.dumps(data))
    return str(path)


def test_a_ground_truth_files_intrinsics_are_read_from_under_its_key(tmp_path):
    gt = {"intrinsics": NUMBERS, "instances": [], "scene": 0, "view": 0}
    assert read_intrinsics(_write(tmp_path / "0000_gt.json", gt)) == EXPECTED


def test_a_top_level_object_is_read_and_other_keys_ignored(tmp_path):
    assert read_intrinsics(_write(tmp_path / "k.json", {**NUMBERS, "model": "d435"})) == EXPECTED


def test_a_whole_number_size_written_as_a_float_is_an_integer(tmp_path):
    path = _write(tmp_path / "k.json", {**NUMBERS, "width": 320.0, "height": 240.0})
    result = read_intrinsics(path)
    assert result == EXPECTED and isinstance(result.width, int) and isinstance(result.height, int)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ([1, 2, 3], "expected a JSON object of camera intrinsics"),
        ({"fx": 1.0, "fy": 1.0, "cx": 0.0}, "missing cy, width, height"),
        ({"intrinsics": {"fx": 1.0}}, "missing fy, cx, cy, width, height"),
        ({**NUMBERS, "fx": -1.0}, "fx and fy must be positive"),
        ({**NUMBERS, "cx": "160"}, "cx must be a finite number"),
        ({**NUMBERS, "width": 320.5}, "width must be a positive integer"),
        ({**NUMBERS, "height": 0}, "height must be a positive integer"),
    ],
)
def test_a_file_without_valid_intrinsics_is_named_with_what_is_wrong(tmp_path, data, message):
    path = _write(tmp_path / "bad.json", data)
    with pytest.raises(CorruptFileError, match=message) as caught:
        read_intrinsics(path)
    assert caught.value.path == path


def test_a_file_that_is_not_json_or_missing_is_named(tmp_path):
    text = tmp_path / "text.json"
    text.write_text("fx=3")
    with pytest.raises(CorruptFileError, match="not valid JSON"):
        read_intrinsics(text)
    with pytest.raises(MissingFileError, match="nope.json"):
        intrinsics_argument(str(tmp_path / "nope.json"))  # a .json value is always a path


def test_the_argument_takes_presets_numbers_and_files(tmp_path):
    assert intrinsics_argument(" nocs-real ") == Intrinsics.nocs_real()
    assert intrinsics_argument("295.5,295.1,160.3,121.1,320,240") == EXPECTED
    assert intrinsics_argument(_write(tmp_path / "k.json", NUMBERS)) == EXPECTED
    extensionless = tmp_path / "camera"
    extensionless.write_text(json.dumps({"intrinsics": NUMBERS}))
    assert intrinsics_argument(str(extensionless)) == EXPECTED
    with pytest.raises(InputError, match="expected nocs-real"):
        intrinsics_argument("295.5,295.1")


def test_an_image_size_completes_four_numbers_only(tmp_path):
    # fx,fy,cx,cy take the image's size; a preset, six numbers and a file keep their own
    size = (320, 240)
    assert intrinsics_argument("295.5,295.1,160.3,121.1", image_size=size) == EXPECTED
    assert intrinsics_argument("295.5,295.1,160.3,121.1").width == 640  # parse's default
    assert intrinsics_argument("nocs-real", image_size=size) == Intrinsics.nocs_real()
    six = "295.5,295.1,160.3,121.1,640,480"
    assert intrinsics_argument(six, image_size=size) == Intrinsics(
        295.5, 295.1, 160.3, 121.1, 640, 480
    )
    wide = dict(NUMBERS, width=640, height=480)
    assert intrinsics_argument(_write(tmp_path / "k.json", wide), image_size=size).width == 640
