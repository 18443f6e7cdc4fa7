"""``catpose estimate --refine`` offers exactly the estimator's refinements."""

import argparse

from catpose.cli.estimate import REFINE_CHOICES, _part_value, add_parser
from catpose.pipeline import REFINEMENTS


def test_refine_choices_are_the_estimators():
    assert tuple(REFINE_CHOICES) == tuple(REFINEMENTS)
    verbs = argparse.ArgumentParser().add_subparsers()
    add_parser(verbs)
    parser = verbs.choices["estimate"]
    action = next(a for a in parser._actions if a.dest == "refine")
    assert tuple(action.choices) == tuple(REFINEMENTS)


def test_the_default_refinement_is_the_estimators():
    from catpose.pipeline import DEFAULT_REFINEMENT

    verbs = argparse.ArgumentParser().add_subparsers()
    add_parser(verbs)
    action = next(a for a in verbs.choices["estimate"]._actions if a.dest == "refine")
    assert action.default == DEFAULT_REFINEMENT


def test_a_fitted_part_prints_in_its_own_units():
    """A lid angle (degrees) to 0.1, a bottle's body height (a fraction) to 0.001."""
    assert _part_value(114.73) == "114.7"
    assert _part_value(0.55149) == "0.551"
