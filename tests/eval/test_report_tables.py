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


def _method(iou50):
    means = {"IoU50": iou50, "IoU75": 1.0, "5deg5cm": 2.0, "10deg5cm": 3.0, "CD": 4.0}
    return {"mean": means}


def test_the_ablation_table_shows_evaluated_rows_and_names_unknown_siblings():
    from catpose.eval.report import ablation_table

    assert ablation_table({"methods": {"ours": _method(50), "ours+icp": _method(60)}}) == ""
    metrics = {
        "methods": {
            "ours": _method(50),
            "ours+icp": _method(60),
            "ours[template-views]": _method(40),
            "ours+icp[template-views]": _method(55),
            "ours+rc[template-views]": _method(65),
            "ours[my-variant]": _method(10),
        }
    }
    rows = ablation_table(metrics).splitlines()[2:]
    assert [r.split(" | ")[0] for r in rows] == [
        "| full (Ours-M)",
        "| full (Ours-M) + ICP",
        "| template views only (no self-training through the renderer)",
        "| template views only + ICP",
        "| template views only + RC",
        "| ours[my-variant]",
    ]
    assert rows[3] == "| template views only + ICP | 55.0 | 1.0 | 2.0 | 3.0 | 4.00 |"
