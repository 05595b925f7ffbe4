"""mvfm/config_files.py: the one loader of structured YAML configs, shared by the rl configs and the recipes.

Both loaders hand their layers and overrides to :func:`load_structured`, so a typo or a wrong type is named the
same way wherever it came from: a ``defaults`` group file, a ``group=name`` file, a config file or an override.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import mvfm.config_files
from mvfm.config_files import find_file
from mvfm.perception.recipe import Recipe, RecipeError, load_recipe
from mvfm.rl.config import FitConfig, load_config


def test_rl_configs_and_recipes_go_through_the_one_loader(monkeypatch):
    calls = []
    real = mvfm.config_files.load_structured

    def spy(schema, layers=(), overrides=(), **options):
        calls.append((schema, [source for source, _ in layers], overrides))
        return real(schema, layers, overrides, **options)

    monkeypatch.setattr(mvfm.config_files, "load_structured", spy)
    cfg = load_config("tiny", ["rl.num_envs=3", "model=tiny"])
    recipe = load_recipe("tiny", ["trainer.max_steps=7"])
    assert cfg.rl.num_envs == 3 and cfg.model.backbone == "resnet18" and recipe.trainer.max_steps == 7
    (fit_schema, fit_sources, fit_overrides), (recipe_schema, recipe_sources, recipe_overrides) = calls
    assert fit_schema is FitConfig and recipe_schema is Recipe
    # the file's ``defaults`` groups first, then the file; a ``group=name`` override is a layer in its place
    assert [s.split(" (")[0] for s in fit_sources] == ["config env=procroom_tiny", "config model=tiny",
                                                       "config file tiny"]
    assert fit_overrides[0] == "rl.num_envs=3" and fit_overrides[1][0].startswith("config model=tiny (")
    assert recipe_sources == ["tiny"] and list(recipe_overrides) == ["trainer.max_steps=7"]


@pytest.fixture
def packaged_configs(monkeypatch, tmp_path):
    """A packaged ``configs/`` of our own, with a model group file of a typo and one of a wrong type."""
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "typo.yaml").write_text("backbon: resnet18\n")
    (tmp_path / "model" / "wrong_type.yaml").write_text("hidden_size: big\n")
    monkeypatch.setattr(mvfm.config_files, "packaged", lambda kind: tmp_path)
    return tmp_path


@pytest.mark.parametrize("group_file,override,message", [
    ("typo", "model.backbon=resnet18",
     "unknown config key 'model.backbon'; valid keys of model: arch, backbone, backbone_channels, backbone_stage, train_backbone,"),
    ("wrong_type", "model.hidden_size=big",
     "config key model.hidden_size must be int (Value 'big' of type 'str' could not be converted to Integer); e.g. "
     "model.hidden_size=512"),
])
def test_a_group_file_and_an_override_are_named_alike(packaged_configs, group_file, override, message):
    config = packaged_configs / "config.yaml"
    config.write_text(f"defaults:\n  - model: {group_file}\n")
    group = f"config model={group_file} ({packaged_configs / 'model' / f'{group_file}.yaml'})"
    for args, source in [((str(config), []), group), ((None, [f"model={group_file}"]), group),
                         ((None, [override]), f"override {override!r}")]:
        with pytest.raises(ValueError) as info:
            load_config(*args)
        assert str(info.value).startswith(f"{source}: {message}")


def test_a_recipe_file_and_an_override_are_named_alike(tmp_path):
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("trainr:\n  max_steps: 3\n")
    messages = []
    for args, source in [((recipe, []), str(recipe)), ((None, ["trainr.max_steps=3"]), "override 'trainr.max_steps=3'")]:
        with pytest.raises(RecipeError) as info:
            load_recipe(*args)
        assert str(info.value).startswith(f"{source}: unknown key 'trainr'; valid keys here: experiment (")
        messages.append(str(info.value).removeprefix(f"{source}: "))
    assert messages[0] == messages[1]


def test_a_group_override_keeps_its_place_among_the_overrides():
    # configs/model/tiny.yaml sets backbone: resnet18; whichever comes later wins
    assert load_config(None, ["model=tiny", "model.backbone=resnet50"]).model.backbone == "resnet50"
    assert load_config(None, ["model.backbone=resnet50", "model=tiny"]).model.backbone == "resnet18"


def _restated(data: dict, base: dict, prefix: str = "") -> list[str]:
    """The keys of ``data`` whose value equals (value and type) the one they would get without them."""
    keys = []
    for key, value in data.items():
        if not isinstance(base, dict) or key not in base:
            continue
        default = base[key]
        if isinstance(value, dict) and isinstance(default, dict) and value and default:
            keys += _restated(value, default, f"{prefix}{key}.")
        elif value == default and type(value) is type(default):
            keys.append(f"{prefix}{key}")
    return keys


def test_no_packaged_config_or_recipe_restates_a_default(tmp_path):
    """A packaged config sets only what differs from FitConfig's defaults (after its ``defaults`` groups), a
    packaged recipe only what differs from Recipe's: a default is then changed in one place."""
    import dataclasses
    from importlib import resources

    from mvfm.config_files import load_yaml_mapping

    restated = {}
    configs = sorted((f for f in (resources.files("mvfm") / "configs").iterdir() if f.name.endswith(".yaml")),
                     key=lambda f: f.name)
    for file in configs:
        data = load_yaml_mapping(str(file))
        groups = tmp_path / f"defaults-of-{file.name}"  # the file's defaults groups alone: what its keys sit on
        groups.write_text("defaults:\n" + "".join(f"  - {e}\n" if isinstance(e, str) else
                                                  "".join(f"  - {k}: {v}\n" for k, v in e.items())
                                                  for e in data.pop("defaults", None) or []))
        restated[f"configs/{file.name}"] = _restated(data, dataclasses.asdict(load_config(str(groups))))
    recipes = sorted((f for f in (resources.files("mvfm") / "recipes").iterdir() if f.name.endswith(".yaml")),
                     key=lambda f: f.name)
    for file in recipes:
        data = load_yaml_mapping(str(file))
        bases = [load_recipe(name) for name in data.pop("defaults", None) or []]  # what its keys sit on
        restated[f"pretrain/{file.name}"] = _restated(data, dataclasses.asdict(bases[-1] if bases else Recipe()))
    assert len(configs) >= 7 and len(recipes) >= 8
    assert {file: keys for file, keys in restated.items() if keys} == {}


BEFORE_COMPOSITION = Path(__file__).parent / "fixtures" / "configs_before_composition"
"""The hand copies the packaged files were before ``defaults`` could name a whole file (configs/compare.yaml
copied configs/cpu_nav.yaml, pretrain/{seg,det,dep}.yaml each other)."""


def test_compare_yaml_on_cpu_nav_is_the_config_it_was():
    from mvfm.config_files import load_yaml_mapping

    assert load_yaml_mapping(str(find_file("configs", "compare")))["defaults"] == ["cpu_nav"]
    assert load_config("configs/compare.yaml") == load_config(str(BEFORE_COMPOSITION / "compare.yaml"))
    assert load_config("configs/compare.yaml") != load_config("configs/cpu_nav.yaml")


@pytest.mark.parametrize("name", ["seg", "det", "dep"])
def test_one_head_recipes_on_their_shared_file_are_the_recipes_they_were(name):
    from mvfm.perception.recipe import load_recipe

    assert load_recipe(f"pretrain/{name}.yaml") == load_recipe(BEFORE_COMPOSITION / f"{name}.yaml")
    assert load_recipe(f"pretrain/{name}.yaml").heads.keys() == {name}


def test_defaults_name_whole_files_and_groups_in_their_order(tmp_path):
    (tmp_path / "base.yaml").write_text("defaults: [tiny]\nrl: {num_envs: 3}\ntrainer: {max_steps: 9}\n")
    (tmp_path / "top.yaml").write_text(f"defaults:\n  - {tmp_path / 'base.yaml'}\n  - model: tiny\n"
                                       "trainer: {max_steps: 7}\n")
    cfg = load_config(str(tmp_path / "top.yaml"))
    tiny = load_config("tiny")
    assert cfg.rl.num_envs == 3 and cfg.trainer.max_steps == 7  # a later layer wins, the file's own keys last
    assert cfg.env == tiny.env and cfg.model.backbone == "resnet18"
    (tmp_path / "a.yaml").write_text(f"defaults: [{tmp_path / 'b.yaml'}]\n")
    (tmp_path / "b.yaml").write_text(f"defaults: [{tmp_path / 'a.yaml'}]\n")
    with pytest.raises(ValueError, match=r"its defaults name .*a\.yaml again \(a cycle\); remove that entry"):
        load_config(str(tmp_path / "a.yaml"))
    (tmp_path / "bad.yaml").write_text("defaults: [{modle: tiny}]\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: a 'defaults' entry 'group: name' needs a group among env, "
                                         r"model, heads, rl, trainer, got 'modle'; a whole config is named by"):
        load_config(str(tmp_path / "bad.yaml"))
    (tmp_path / "missing.yaml").write_text("defaults: [no_such_config]\n")
    with pytest.raises(ValueError, match="config file no_such_config does not exist, as a path or as a packaged "
                                         "name; packaged: .*cpu_nav"):
        load_config(str(tmp_path / "missing.yaml"))
