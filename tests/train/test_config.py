"""Recipes: strict YAML loading, overrides, the shipped recipes."""

from pathlib import Path

import pytest
import yaml

from catpose.errors import ConfigError, CorruptFileError
from catpose.train.config import config_to_dict, load_config

RECIPES = Path(__file__).resolve().parents[2] / "training"


@pytest.mark.parametrize("name", ["paper", "cpu", "smoke"])
def test_shipped_recipes_load(name):
    config = load_config(RECIPES / f"{name}.yaml")
    assert config.name == name


def test_paper_recipe_has_the_papers_settings():
    c = load_config(RECIPES / "paper.yaml")
    assert (c.deform.optim.lr, c.register.optim.lr) == (1e-4, 2e-5)
    assert c.deform.optim.epochs == c.register.optim.epochs == 50
    assert c.deform.optim.halve_every == 10
    assert (c.deform.loss.chamfer, c.deform.loss.laplacian, c.deform.loss.normal) == (3, 0.1, 0.01)
    assert (c.register.loss.geometric, c.register.loss.correspondence) == (10, 0.1)
    m = c.register.model
    assert (m.k, m.train_groups, m.train_group_size, m.test_groups, m.test_group_size) == (
        400,
        10,
        40,
        100,
        4,
    )


def test_unknown_keys_and_wrong_types_name_their_path(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"deform": {"optim": {"lr": 1e-3, "epoch": 3}}}))
    with pytest.raises(ConfigError, match=r"deform\.optim: unknown key epoch"):
        load_config(bad)
    bad.write_text(yaml.safe_dump({"data": {"batch_size": "eight"}}))
    with pytest.raises(ConfigError, match=r"data\.batch_size: expected an integer"):
        load_config(bad)
    with pytest.raises(ConfigError, match="deform.model.channels"):
        load_config(None, ["deform.model.channels=[1, 2]"])
    with pytest.raises(ConfigError, match="at least 1"):
        load_config(None, ["data.batch_size=0"])
    with pytest.raises(ConfigError, match="renderer"):
        load_config(None, ["register.render.renderer=raytracer"])
    bad.write_text("data: [unclosed")
    with pytest.raises(CorruptFileError, match="YAML"):
        load_config(bad)


def test_overrides_apply_and_the_resolved_config_round_trips(tmp_path):
    config = load_config(
        RECIPES / "smoke.yaml", ["deform.optim.epochs=7", "register.render.window=48"]
    )
    assert config.deform.optim.epochs == 7 and config.register.render.window == 48
    saved = tmp_path / "config.yaml"
    saved.write_text(yaml.safe_dump(config_to_dict(config)))
    assert load_config(saved) == config
    with pytest.raises(ConfigError, match="key=value"):
        load_config(None, ["deform.optim.epochs"])


@pytest.mark.parametrize("text", ["? \n", "1: 2\n", "null: x\n"])
def test_keys_that_are_not_strings_are_config_errors_in_recipes_and_specs(tmp_path, text):
    from catpose.scenes.spec import load_spec

    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(path)
    with pytest.raises(ConfigError, match="unknown scene spec keys"):
        load_spec(path)
