"""Category of each mask instance: --category, a NOCS meta, an id=category map."""

import pytest

from catpose.errors import InputError, UnknownCategoryError
from catpose.instances import assign_categories, parse_category_map


def test_meta_class_ids_are_the_nocs_ones_and_other_classes_are_skipped():
    meta = [(1, 6, "mug_a"), (2, 5, "laptop_b"), (3, 0, "distractor"), (4, 1, "bottle")]
    got = assign_categories([1, 2, 3, 4, 7], meta=meta)
    assert got.categories == {1: "mug", 2: "laptop", 4: "bottle"}
    assert got.skipped == {3: "class 0", 7: "not listed"}
    assert got.skipped_line() == (
        "skipped 2 instance(s) of no known category: 3 (class 0), 7 (not listed)"
    )


def test_one_category_for_every_instance():
    got = assign_categories([3, 1], category="Bowl")
    assert got.categories == {1: "bowl", 3: "bowl"} and not got.skipped
    assert got.skipped_line() == ""


def test_category_map_by_name_or_nocs_id():
    assert parse_category_map("1=mug, 2=laptop,3=4") == {1: "mug", 2: "laptop", 3: "can"}
    got = assign_categories([1, 2, 5], mapping={2: "mug", 1: "camera"})
    assert list(got.categories) == [1, 2] and got.skipped == {5: "not listed"}


@pytest.mark.parametrize(
    "text, message",
    [
        ("1mug", "is not ID=CATEGORY"),
        ("a=mug", "instance id 'a' is not a number"),
        ("0=mug", "not in 1..254"),
        ("1=mug,1=bowl", "instance 1 twice"),
        (" , ", "--categories is empty"),
        ("1=", "is not ID=CATEGORY"),
    ],
)
def test_bad_category_maps_name_what_is_wrong(text, message):
    with pytest.raises(InputError, match=message):
        parse_category_map(text)


def test_a_category_outside_the_six_is_refused():
    with pytest.raises(UnknownCategoryError, match="teapot"):
        parse_category_map("1=teapot")
    with pytest.raises(UnknownCategoryError, match="9"):
        parse_category_map("1=9")
    with pytest.raises(UnknownCategoryError, match="teapot"):
        assign_categories([1], category="teapot")


def test_sources_must_be_exactly_one_and_ids_must_be_in_the_mask():
    with pytest.raises(InputError, match="exactly one of --category, --meta or --categories$"):
        assign_categories([1])
    with pytest.raises(InputError, match=r"\(got --category and --meta\)"):
        assign_categories([1], category="mug", meta=[(1, 6, "m")])
    with pytest.raises(InputError, match=r"f_meta.txt: instance id\(s\) 4 not in the mask"):
        assign_categories([1, 2], meta=[(1, 6, "m"), (4, 2, "b")], meta_source="f_meta.txt")
    with pytest.raises(InputError, match=r"--categories: instance id\(s\) 3, 9 not in the mask"):
        assign_categories([1], mapping={3: "mug", 9: "can", 1: "bowl"})
    with pytest.raises(InputError, match="listed twice"):
        assign_categories([1], meta=[(1, 6, "m"), (1, 2, "b")])
    with pytest.raises(InputError, match="no instance of the six categories"):
        assign_categories([1, 2], meta=[(1, 0, "d")])
