"""The one env factory (mvfm/envs/registry.py env_factory): name parsing, option policy, metadata, pickling."""

from __future__ import annotations

import pickle

import pytest

import mvfm.envs
from mvfm.envs.registry import ENVS, EnvError, env_factory, resolve
from mvfm.registry import PluginError
from mvfm.rl.build import EnvInfo

DECLARED = "tests.envs.declared_env"


@pytest.fixture
def declared():
    """VariantEnv registered the way an mvfm.envs entry point is: a name and an entry point, no metadata."""
    ENVS.register("test-variant", f"{DECLARED}:VariantEnv", distribution="test-dist")
    yield "test-variant"
    ENVS._specs.pop("test-variant", None)
    ENVS._loaded.pop("test-variant", None)


def test_one_error_type_for_names_arguments_and_options():
    assert issubclass(EnvError, PluginError) and issubclass(EnvError, LookupError) and issubclass(EnvError, ValueError)
    with pytest.raises(EnvError, match="takes no ':argument'"):
        resolve("procroom:kitchen")
    with pytest.raises(EnvError, match="needs an argument"):
        resolve("gym")
    with pytest.raises(EnvError, match="unknown option 'frame_size' for env 'procroom'; valid options: rooms"):
        env_factory("procroom", {"frame_size": 64})
    with pytest.raises(PluginError, match="no env named 'procrom'.*procroom"):
        resolve("procrom")
    with pytest.raises(EnvError, match="neither a registered env"):
        resolve("no.such.module:Env")


def test_offered_settings_pass_only_where_accepted():
    factory = env_factory(f"{DECLARED}:PlainEnv", {"colour": 7}, offered={"frame_size_px": 8, "rooms": ["x"]})
    assert factory.options == {"colour": 7, "frame_size_px": 8}  # rooms: PlainEnv does not take it
    env = factory()
    assert env.reset()[0]["rgb"].shape == (8, 8, 3) and int(env.reset()[0]["rgb"][0, 0, 0]) == 7
    with pytest.raises(EnvError, match="unknown option 'rooms'.*valid options: frame_size_px, colour"):
        env_factory(f"{DECLARED}:PlainEnv", {"rooms": ["x"]})


def test_entry_point_envs_declare_their_metadata(declared):
    ref = resolve(f"{declared}:blue")
    assert ref.argument == "blue" and ref.metadata["argument_name"] == "variant"
    assert mvfm.envs.describe(ENVS.spec(declared)) == "a declared test env"
    env = mvfm.envs.make(f"{declared}:blue", colour=3)
    assert env.variant == "blue" and env.colour == 3
    with pytest.raises(EnvError, match="needs an argument"):
        mvfm.envs.make(declared)
    with pytest.raises(EnvError, match="unknown option 'variant'"):  # the argument is given by the name only
        env_factory(f"{declared}:blue", {"variant": "red"})


def test_factories_pickle_and_build_in_another_process_image(declared):
    factory = env_factory(f"{declared}:green", {"frame_size_px": 4})
    clone = pickle.loads(pickle.dumps(factory))
    assert clone == factory and clone().variant == "green"
    assert clone.kwargs() == {"frame_size_px": 4, "variant": "green"}


def test_env_info_stores_the_name_and_options_and_reads_old_checkpoints(declared):
    new = EnvInfo(f"{declared}:green", {"frame_size_px": 4}, 2, (4, 4), None, False)
    d = new.to_dict()
    assert "entry_point" not in d and d["name"] == f"{declared}:green" and d["options"] == {"frame_size_px": 4}
    assert EnvInfo.from_dict(d) == new
    # before the registry factory, checkpoints stored the module path and the kwargs with the argument
    old = {"name": f"{declared}:green", "entry_point": "old.module.that.moved:VariantEnv",
           "kwargs": {"frame_size_px": 4, "variant": "green"}, "num_actions": 2, "frame_hw": [4, 4],
           "class_names": None, "has_target": False}
    info = EnvInfo.from_dict(old)
    assert info == new and info.factory()().variant == "green"
