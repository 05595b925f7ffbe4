"""Each head actually learns: a short pretraining on a tiny rendered ProcRoom set beats a trivial predictor.

The trivial predictors (mvfm.perception.pretrain.trivial_metrics) are scored with the head's own metrics on the
held-out frames (other train floor plans than the training frames): seg predicts the training frames' majority
label everywhere, dep their mean depth everywhere, det each class's mean training box at its frequency (the
prior-box predictor).

Budget: 2 shared CPU cores, one thread per test, a couple of minutes at most.

- dep learns on its own from the tiny recipe's 64x64 frames of all four room types: 200 steps of lcnet_050.
- seg and det learn in one joint run (``mvfm pretrain all``, as the recipes train them) of
  ``pretrain/tiny_objects.yaml``: 96x96 frames of bedrooms and living rooms (16 train plans, 20 frames each, all
  from object views, i.e. near a visible target object), a resnet18 trunk with a 128-channel f_im, 200 steps, and
  median-frequency class weighting for seg. docs/decisions.md ("pretrain/tiny_objects.yaml") says why each
  setting is needed and what the recipe scores.
"""

import pytest

from mvfm.perception.pretrain import RunOptions, run_pretraining
from mvfm.perception.recipe import RECIPE_DIR, load_recipe


def pretrain(tmp_path, recipe, target, overrides=()):
    recipe = load_recipe(RECIPE_DIR / recipe, ["trainer.progress_bar=false", *overrides])
    return run_pretraining(target, recipe, RunOptions(runs_dir=str(tmp_path), tracking_uri="none"))


LCNET_200 = ["backbone.name=lcnet_050", "backbone.out_channels=128", "trainer.learning_rate=0.005",
             "trainer.warmup_steps=10", "trainer.max_steps=200", "trainer.val_every_n_steps=200",
             "trainer.checkpoint_every_n_steps=200"]


@pytest.mark.slow
def test_dep_beats_the_mean_depth(tmp_path):
    summary = pretrain(tmp_path, "tiny.yaml", "dep", LCNET_200)
    learned, trivial = summary["metrics"]["dep"]["abs_rel"], summary["trivial"]["dep"]["abs_rel"]
    assert learned < 0.92 * trivial, (learned, trivial)


@pytest.mark.slow
def test_seg_and_det_beat_majority_class_and_prior_boxes_on_rendered_frames(tmp_path):
    summary = pretrain(tmp_path, "tiny_objects.yaml", "all")
    assert summary["global_step"] == 200
    learned, trivial = summary["metrics"], summary["trivial"]
    assert learned["seg"]["miou"] > trivial["seg"]["miou"] + 0.01, (learned["seg"], trivial["seg"])
    assert learned["det"]["map_50"] > trivial["det"]["map_50"] + 0.01, (learned["det"], trivial["det"])
    assert learned["dep"]["abs_rel"] < trivial["dep"]["abs_rel"], (learned["dep"], trivial["dep"])
    oracle = summary["cell_oracle"]["seg"]  # the true fractions of the 16-px cells of its score maps
    assert oracle["stride_px"] == 16 and trivial["seg"]["miou_present"] < oracle["miou_present"] < 1.0, oracle
