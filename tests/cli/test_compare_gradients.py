"""``catpose compare-gradients`` on the smoke preset: outputs and what they must show."""

import json
from pathlib import Path

import yaml

from catpose.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_smoke_study_writes_results_and_silhouette_gradients_win(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text(
        "# header\n\n<!-- study-results:begin -->\nold\n<!-- study-results:end -->\ntail\n"
    )
    code = main([
        "compare-gradients", "--out", str(tmp_path / "study"), "--preset",
        str(ROOT / "renderers" / "smoke.yaml"), "--update-readme", str(readme), "--quiet",
    ])  # fmt: skip
    assert code == 0
    results = json.loads((tmp_path / "study" / "results.json").read_text())
    assert {c["case"] for c in results["cases"]} == {"cube", "cube+wall"}
    png = (tmp_path / "study" / "derivatives_tx.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    for case in results["cases"]:
        depth = case["losses"]["depth"]["renderers"]
        # The silhouette-aware estimator agrees with finite differences; interior-only
        # gradients of a depth loss miss the silhouette term.
        assert depth["mitsuba-edge"]["relative_error"] < 0.15
        assert depth["mitsuba-edge"]["cosine"] > 0.98
        assert (
            depth["mitsuba-interior"]["relative_error"]
            > 2 * depth["mitsuba-edge"]["relative_error"]
        )
        assert len(case["losses"]["depth"]["reference"]) == 7
    recovery = results["recovery"]["cube"]["mitsuba-edge"]
    assert recovery["rotation_error_deg"] >= 0 and recovery["seconds"] > 0
    text = readme.read_text()
    assert "old" not in text and text.startswith("# header") and text.rstrip().endswith("tail")
    assert "| mitsuba-edge | depth |" in text
    assert "| mitsuba-edge | depth |" in capsys.readouterr().out


def test_bad_presets_are_one_line_errors(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"name": "x", "renderers": [{"name": "a", "kind": "nope"}]}))
    assert main(["compare-gradients", "--out", str(tmp_path), "--preset", str(bad)]) == 2
    assert "kind must be mitsuba or softras" in capsys.readouterr().err
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text(yaml.safe_dump({"name": "x", "colour": 3}))
    assert main(["compare-gradients", "--out", str(tmp_path), "--preset", str(unknown)]) == 2
    assert "unknown study preset keys: colour" in capsys.readouterr().err
    assert (
        main(["compare-gradients", "--out", str(tmp_path), "--preset", str(tmp_path / "no.yaml")])
        == 2
    )
    assert "no.yaml" in capsys.readouterr().err
