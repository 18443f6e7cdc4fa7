"""report.md's shape table: per-category ratio deformed / template and the mean row,
hand-worked."""

from catpose.eval.report import _shape_table


def test_the_shape_table_gives_ratios_and_the_mean_row():
    metrics = {
        "methods": {
            "ours": {
                "per_category": {"mug": {"CD": 2.0}, "can": {"CD": 3.0}},
                "template_CD": {"mug": 4.0, "can": 2.0},
            }
        }
    }
    rows = _shape_table(metrics).splitlines()
    assert rows[2] == "| ours | mug | 4.00 | 2.00 | 0.50 |"
    assert rows[3] == "| ours | can | 2.00 | 3.00 | 1.50 |"
    # the mean row averages each column first: 2.5 / 3.0
    assert rows[4] == "| ours | **mean** | 3.00 | 2.50 | 0.83 |"


def test_a_zero_or_missing_template_cd_gives_no_ratio():
    metrics = {
        "methods": {
            "ours": {"per_category": {"mug": {"CD": 1.0}, "can": {"CD": 1.0}},
                     "template_CD": {"mug": 0.0}},
        }
    }  # fmt: skip
    rows = _shape_table(metrics).splitlines()
    assert rows[2].endswith("| – |") and rows[3].endswith("| – |")
