"""Pretraining recipes (``pretrain/*.yaml``): the schema, its loading and validation, and the targets.

A recipe is a structured config (:class:`Recipe`, dataclasses + OmegaConf, a docstring per field). Loading
validates it: an unknown key or a wrong type raises :class:`RecipeError` naming the key and the allowed keys or
the expected type. The run itself (``mvfm pretrain``) is :func:`mvfm.perception.pretrain.run_pretraining`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from mvfm import config_files, run_engine
from mvfm.config_files import find_file, packaged
from mvfm.envs.procroom.catalog import ROOM_TYPES

ALL_HEADS = ("seg", "dep", "det")
"""What ``mvfm pretrain all`` trains jointly."""
RECIPE_DIR: Traversable = packaged("recipes")
"""The packaged recipes (``mvfm/recipes/``; the checkout's ``pretrain/`` links to them)."""


class RecipeError(ValueError):
    """A recipe key is unknown, has the wrong type or a value outside the allowed ones."""


# -- the recipe schema --------------------------------------------------------------------------------------
@dataclass
class StyleAugmentationConfig:
    """Style augmentation between rendering styles of the simulator (mvfm.perception.style)."""

    method: str = "none"
    """none, reinhard or fda: restyle a training frame towards another training frame (another room)."""
    probability: float = 0.5
    """Chance that a training frame is restyled."""
    fda_beta: float = 0.05
    """FDA window half-width as a fraction of the frame size."""


@dataclass
class ExternalConfig:
    """An external dataset on disk, style-transferred into the simulator's look (mvfm.perception.external)."""

    kind: str = "image_mask"
    """image_mask (segmentation), image_depth (depth) or coco (boxes)."""
    path: str = ""
    """Root folder (image_mask / image_depth: with images/ and masks/ or depth/) or COCO image folder."""
    class_map: str | None = None
    """JSON/YAML file mapping source label ids (image_mask) or COCO category names to ProcRoom class names."""
    annotations: str | None = None
    """COCO instances JSON (coco only)."""
    style: str = "reinhard"
    """none, reinhard or fda: the transfer into the simulator's style (references: rendered train frames)."""
    fda_beta: float = 0.05
    """FDA window half-width as a fraction of the frame size."""
    depth_png_scale_m: float = 0.001
    """Metres per unit of a 16-bit depth PNG (0.001: millimetres, as NYU)."""


@dataclass
class DataConfig:
    """The rendered pretraining dataset and its loaders (mvfm.perception.shards, mvfm.perception.datamodule)."""

    room_types: list[str] = field(default_factory=lambda: list(ROOM_TYPES))
    """Room types whose *train* floor plans are rendered."""
    rooms_per_type: int | None = None
    """Training floor plans per room type (None: every train plan not held out)."""
    holdout_rooms_per_type: int = 2
    """Floor plans per room type held out for validation, from ``holdout_split`` (never test plans)."""
    holdout_split: str = "train"
    """Where the held-out plans come from: train (other train plans) or val (the val plans, so that every train
    plan can serve training; the navigation policy never trains on val plans either)."""
    train_views_per_room: int = 200
    """Frames rendered per training room (random reachable poses of random arrangements)."""
    holdout_views_per_room: int = 50
    """Frames rendered per held-out room."""
    frame_size_px: int = 128
    """Square frame size in pixels."""
    seed: int = 0
    """Seed of the room selection and the rendering."""
    modalities: list[str] = field(default_factory=lambda: ["depth", "semantic", "boxes"])
    """Rendered ground truth (the heads' needs are added); rendering all of it lets seg/dep/det share one dataset."""
    stereo_baseline_m: float | None = None
    """Render right-eye frames with this baseline (needed by a stereo-mode depth head)."""
    object_view_fraction: float = 0.0
    """Fraction of frames rendered from object views (within 2 m of a visible target object) rather than
    uniformly random poses: objects then fill more of the frame."""
    holdout_object_view_fraction: float | None = None
    """Object-view fraction of the held-out frames (None: ``object_view_fraction``; 0: uniformly random states,
    the views an agent has)."""
    views_per_arrangement: int = 20
    """Frames rendered from one random arrangement of a room before the next arrangement is drawn."""
    max_frames_in_memory: int = 20000
    """Training parts with more frames than this are streamed from disk, a buffer of shards at a time."""
    stream_buffer_shards: int = 16
    """Shards a stream holds in memory at a time (their frames are shuffled together)."""
    shard_size: int = 256
    """Frames per shard file."""
    cache_dir: str | None = None
    """Where datasets are stored (None: <runs-dir>/datasets); the same parameters reuse the same folder."""
    batch_size: int = 16
    """Frames per batch."""
    num_workers: int = 0
    """DataLoader worker processes."""
    style_augmentation: StyleAugmentationConfig = field(default_factory=StyleAugmentationConfig)
    """Style augmentation between rendering styles."""
    external: list[ExternalConfig] = field(default_factory=list)
    """External datasets added to the training frames (only for heads whose ground truth they provide)."""


@dataclass
class BackboneConfig:
    """The feature-extraction backbone M_ext (mvfm.perception.backbone)."""

    name: str = "resnet18"
    """timm model name (resnet50 as in the paper; resnet18 for CPU)."""
    out_channels: int = 1024
    """Channels of f_im."""
    feature_stage: str = "conv5"
    """Where f_im is taken: conv5 (the paper: the last stage dilated to stride 16) or conv4 (the stage natively at
    stride 16, later stages not built, so the forward pass is cheaper)."""
    weights_path: str | None = None
    """Trunk weights file (ImageNet-style state dict) to start from; nothing is downloaded."""
    checkpoint: str | None = None
    """A backbone.pt from an earlier run (set by --backbone); its name/out_channels win."""
    freeze: bool | None = None
    """Keep the backbone fixed; None: frozen exactly when a checkpoint is given."""


@dataclass
class TrainerConfig(run_engine.TrainerConfig):
    """Optimisation and the Lightning Trainer (the keys every stage shares: :class:`mvfm.run_engine.TrainerConfig`).

    A step is one optimizer step on a batch of ``data.batch_size`` frames.
    """

    seed: int = 0
    """Seed of weights initialisation and data order."""
    learning_rate: float = 1e-3
    """Peak AdamW learning rate."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    warmup_steps: int = 100
    """Linear warm-up steps before the cosine decay."""
    val_every_n_steps: int = 500
    """Validate on the held-out frames every this many steps."""
    precision: str = "32-true"
    """Lightning precision: 32-true, 16-mixed, bf16-mixed."""


@dataclass
class ShowConfig:
    """The ``--show`` figure of predictions vs ground truth on held-out frames."""

    num_frames: int = 4
    """Held-out frames shown (one row each)."""
    score_threshold: float = 0.3
    """Detections drawn above this score."""


@dataclass
class Recipe:
    """A pretraining recipe (pretrain/*.yaml)."""

    experiment: str = "pretrain"
    """MLflow experiment name."""
    data: DataConfig = field(default_factory=DataConfig)
    """The rendered dataset."""
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    """The backbone."""
    heads: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per head name, keyword options of its constructor (e.g. det: {anchor_sizes_px: [16, 32, 48]})."""
    loss_weights: dict[str, float] = field(default_factory=dict)
    """Per head name, the weight of its loss in the joint sum (1.0 when absent)."""
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    """Optimisation."""
    show: ShowConfig = field(default_factory=ShowConfig)
    """The --show figure."""


def load_recipe(path: str | Path | Traversable | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Recipe:
    """Read a recipe (a path, or a packaged name such as ``pretrain/tiny.yaml``; None: the defaults) plus
    ``key=value`` overrides, validated against :class:`Recipe` by the one config loader."""
    layers: list[tuple[str, dict[str, Any]]] = []
    if path is not None:
        file = path if not isinstance(path, (str, Path)) else find_file("recipes", path, RecipeError)
        if not file.is_file():
            raise RecipeError(f"recipe {path} does not exist")
        # ``defaults: [one_head]``: a whole recipe (with its own defaults) first, the file's own keys over it
        layers = config_files.file_layers("recipes", file, "recipe", "trainer: {max_steps: 100}", label=str(path))
    recipe = config_files.load_structured(Recipe, layers, overrides, error=RecipeError)
    validate_recipe(recipe)
    return recipe


def _check_choice(key: str, value: Any, allowed: tuple[str, ...] | list[str]) -> None:
    if value not in allowed:
        raise RecipeError(f"recipe key {key!r} is {value!r}; allowed values: {', '.join(map(str, allowed))}")


def validate_recipe(recipe: Recipe) -> None:
    """Value checks OmegaConf's types cannot express (choices and ranges)."""
    from mvfm.envs.contract import OPTIONAL_MODALITIES
    from mvfm.perception.backbone import FEATURE_STAGES
    from mvfm.perception.external import EXTERNAL_KINDS
    from mvfm.perception.style import STYLE_METHODS

    for t in recipe.data.room_types:
        _check_choice("data.room_types", t, ROOM_TYPES)
    _check_choice("data.holdout_split", recipe.data.holdout_split, ("train", "val"))
    for m in recipe.data.modalities:
        _check_choice("data.modalities", m, OPTIONAL_MODALITIES)
    _check_choice("data.style_augmentation.method", recipe.data.style_augmentation.method, STYLE_METHODS)
    for i, ext in enumerate(recipe.data.external):
        _check_choice(f"data.external[{i}].kind", ext.kind, EXTERNAL_KINDS)
        _check_choice(f"data.external[{i}].style", ext.style, STYLE_METHODS)
        if not ext.path:
            raise RecipeError(f"recipe key 'data.external[{i}].path' is empty; give the dataset's folder")
    _check_choice("backbone.feature_stage", recipe.backbone.feature_stage, FEATURE_STAGES)
    _check_choice("trainer.precision", recipe.trainer.precision, ("32-true", "32", "16-mixed", "bf16-mixed"))
    positive = {
        "data.frame_size_px": recipe.data.frame_size_px, "data.batch_size": recipe.data.batch_size,
        "data.train_views_per_room": recipe.data.train_views_per_room,
        "data.holdout_views_per_room": recipe.data.holdout_views_per_room,
        "trainer.max_steps": recipe.trainer.max_steps, "trainer.val_every_n_steps": recipe.trainer.val_every_n_steps,
        "trainer.checkpoint_every_n_steps": recipe.trainer.checkpoint_every_n_steps,
        "data.views_per_arrangement": recipe.data.views_per_arrangement,
        "data.stream_buffer_shards": recipe.data.stream_buffer_shards,
    }
    for key, value in positive.items():
        if value < 1:
            raise RecipeError(f"recipe key {key!r} must be at least 1, got {value}")
    if recipe.data.frame_size_px % 16:
        raise RecipeError(f"recipe key 'data.frame_size_px' must be a multiple of 16 (the backbone's stride), "
                          f"got {recipe.data.frame_size_px}")


def recipe_to_yaml(recipe: Recipe) -> str:
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(OmegaConf.structured(recipe))


def default_recipe_path(target: str) -> Path | Traversable | None:
    """``pretrain/<target>.yaml`` (the current folder first, then the packaged recipes), or None."""
    for folder in (Path.cwd() / "pretrain", RECIPE_DIR):
        candidate = folder / f"{target}.yaml"
        if candidate.is_file():
            return candidate
    return None


def heads_of_target(target: str) -> list[str]:
    """``all`` -> seg, dep, det; any other name -> that installed head (unknown names list the installed)."""
    from mvfm.perception.head import HEADS

    names = list(ALL_HEADS) if target == "all" else [target]
    for name in names:
        HEADS.spec(name)  # raises PluginError listing the installed heads
    return names
