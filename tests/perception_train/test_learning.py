"""Each head actually learns: a short pretraining beats a trivial predictor on held-out frames.

The trivial predictors (mvfm.perception.pretrain.trivial_metrics) are scored with the head's own metrics:
seg predicts the training frames' majority label everywhere, dep their mean depth everywhere, det no boxes.

Budget and settings (2 shared CPU cores, one thread, a few hundred steps at most, lcnet_050 as the backbone
because it is ~4x cheaper per step than resnet18 at 64x64):

- dep trains on real ProcRoom frames (the tiny recipe's rooms): 200 steps are enough for AbsRel to drop well
  below the mean-depth predictor's.
- seg and det use an easier tiny setting, the synthetic renderer of ``fakes.py`` (1-2 large, uniformly
  coloured objects on a wall/floor), rendered through the same dataset pipeline. On real 64x64 ProcRoom frames
  objects cover ~9% of the pixels, so in this budget a from-scratch segmenter still predicts background
  everywhere (= the majority predictor) and R-FCN finds no box (mAP 0 = the no-box predictor); measured in
  the final report. Larger budgets (pretrain/seg.yaml, det.yaml) are what learns them on ProcRoom.
"""

import pytest

from mvfm.perception.pretrain import RECIPE_DIR, RunOptions, load_recipe, run_pretraining
from tests.perception_train import fakes

CHEAP = [
    "backbone.name=lcnet_050", "backbone.out_channels=128", "trainer.learning_rate=0.005",
    "trainer.progress_bar=false", "trainer.warmup_steps=10",
]


def pretrain(tmp_path, target, steps, extra=(), render=None):
    overrides = [*CHEAP, f"trainer.max_steps={steps}", f"trainer.val_every_n_steps={steps}",
                 f"trainer.checkpoint_every_n_steps={steps}", *extra]
    recipe = load_recipe(RECIPE_DIR / "tiny.yaml", overrides)
    return run_pretraining(target, recipe, RunOptions(runs_dir=str(tmp_path), tracking_uri="none"), render=render)


SYNTHETIC = ["data.train_views_per_room=16", "data.holdout_views_per_room=8"]


@pytest.mark.slow
def test_seg_beats_the_majority_class(tmp_path):
    summary = pretrain(tmp_path, "seg", 120, SYNTHETIC, render=fakes.fake_render_views)
    learned, trivial = summary["metrics"]["seg"]["miou"], summary["trivial"]["seg"]["miou"]
    assert learned > trivial + 0.03, (learned, trivial)


@pytest.mark.slow
def test_dep_beats_the_mean_depth(tmp_path):
    summary = pretrain(tmp_path, "dep", 200)
    learned, trivial = summary["metrics"]["dep"]["abs_rel"], summary["trivial"]["dep"]["abs_rel"]
    assert learned < 0.92 * trivial, (learned, trivial)


@pytest.mark.slow
def test_det_beats_no_boxes(tmp_path):
    summary = pretrain(tmp_path, "det", 120, SYNTHETIC, render=fakes.fake_render_views)
    learned, trivial = summary["metrics"]["det"]["map_50"], summary["trivial"]["det"]["map_50"]
    assert trivial == 0.0
    assert learned > 0.02, learned
