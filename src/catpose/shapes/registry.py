"""The six NOCS categories: ids, symmetry and realistic metric sizes."""

from __future__ import annotations

from dataclasses import dataclass

from catpose.errors import UnknownCategoryError

__all__ = ["CategoryInfo", "CATEGORIES", "CATEGORY_INFO", "category_info"]


@dataclass(frozen=True)
class CategoryInfo:
    """A category of the NOCS benchmark.

    Attributes:
        name: Category name.
        nocs_id: Class id in NOCS files (1-6; 0 is a distractor).
        symmetric: Rotationally symmetric about the object's +y axis (for mug: only when
            the handle is hidden, which the evaluation decides per instance).
        height_range: Realistic metric size in metres of the extent ``size_axis`` names.
        size_axis: Which extent ``height_range`` refers to: ``"y"`` (height), ``"x"``
            (width: laptops and cameras, whose height depends on the lid angle or grip, and
            bowls, from plates to deep bowls) or ``"max"`` (the larger of the two: cans
            from tuna tins to tall drinks, bottles from squat jars, mugs from espresso cups).
    """

    name: str
    nocs_id: int
    symmetric: bool
    height_range: tuple[float, float]
    size_axis: str = "y"


CATEGORY_INFO: dict[str, CategoryInfo] = {
    info.name: info
    for info in (
        CategoryInfo("bottle", 1, True, (0.12, 0.32), "max"),
        CategoryInfo("bowl", 2, True, (0.12, 0.26), "x"),
        CategoryInfo("camera", 3, False, (0.10, 0.16), "x"),
        CategoryInfo("can", 4, True, (0.08, 0.17), "max"),
        CategoryInfo("laptop", 5, False, (0.28, 0.40), "x"),
        CategoryInfo("mug", 6, False, (0.08, 0.16), "max"),
    )
}
CATEGORIES: tuple[str, ...] = tuple(CATEGORY_INFO)


def category_info(category: str | int) -> CategoryInfo:
    """Look a category up by name or NOCS id.

    Raises:
        UnknownCategoryError: not one of the six.
    """
    if isinstance(category, int) and not isinstance(category, bool):
        for info in CATEGORY_INFO.values():
            if info.nocs_id == category:
                return info
    elif isinstance(category, str) and category.lower() in CATEGORY_INFO:
        return CATEGORY_INFO[category.lower()]
    raise UnknownCategoryError(
        f"unknown category {category!r}; choose one of {', '.join(CATEGORIES)} (or NOCS ids 1-6)"
    )
