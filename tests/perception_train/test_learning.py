"""Each head actually learns: a short pretraining on a tiny rendered ProcRoom set beats a trivial predictor.

The trivial predictors (mvfm.perception.pretrain.trivial_metrics) are scored with the head's own metrics on the
held-out frames (other train floor plans than the training frames): seg predicts the training frames' majority
label everywhere, dep their mean depth everywhere, det no boxes.

Budget: 2 shared CPU cores, one thread per test, a couple of minutes at most.

- dep learns on its own from the tiny recipe's 64x64 frames of all four room types: 200 steps of lcnet_050.
- seg and det learn in one joint run (``mvfm pretrain all``, as the recipes train them): 96x96 frames of bedrooms
  and living rooms (16 train plans, 20 frames each, all from object views, i.e. near a visible target object),
  a resnet18 trunk with a 128-channel f_im, 200 steps, the tiny recipe's median-frequency class weighting for seg.
  Each setting was needed, measured on this machine (held-out score vs trivial, 200 steps unless said):
  on 64x64 frames of all room types seg stays within 0.002 mIoU of the majority predictor; lcnet_050/lcnet_100
  stay at it even at 128x128 and 400 steps; without class weighting resnet18 gains only ~0.01 mIoU; det alone
  reaches mAP@0.5 0.006 at 96x96 (0.017 at 128x128), trained jointly with seg and dep 0.028.
"""

import pytest

from mvfm.perception.pretrain import RECIPE_DIR, RunOptions, load_recipe, run_pretraining


def pretrain(tmp_path, target, steps, extra=()):
    overrides = [f"trainer.max_steps={steps}", f"trainer.val_every_n_steps={steps}",
                 f"trainer.checkpoint_every_n_steps={steps}", "trainer.progress_bar=false",
                 "trainer.warmup_steps=10", *extra]
    recipe = load_recipe(RECIPE_DIR / "tiny.yaml", overrides)
    return run_pretraining(target, recipe, RunOptions(runs_dir=str(tmp_path), tracking_uri="none"))


LCNET = ["backbone.name=lcnet_050", "backbone.out_channels=128", "trainer.learning_rate=0.005"]
OBJECT_VIEWS = [
    "backbone.name=resnet18", "backbone.out_channels=128", "trainer.learning_rate=0.002",
    "data.room_types=[bedroom,living_room]", "data.rooms_per_type=8", "data.train_views_per_room=20",
    "data.frame_size_px=96", "data.object_view_fraction=1.0", "heads.det.anchor_sizes_px=[24,48,80]",
]


@pytest.mark.slow
def test_dep_beats_the_mean_depth(tmp_path):
    summary = pretrain(tmp_path, "dep", 200, LCNET)
    learned, trivial = summary["metrics"]["dep"]["abs_rel"], summary["trivial"]["dep"]["abs_rel"]
    assert learned < 0.92 * trivial, (learned, trivial)


@pytest.mark.slow
def test_seg_and_det_beat_majority_class_and_no_boxes_on_rendered_frames(tmp_path):
    summary = pretrain(tmp_path, "all", 200, OBJECT_VIEWS)
    learned, trivial = summary["metrics"], summary["trivial"]
    assert learned["seg"]["miou"] > trivial["seg"]["miou"] + 0.01, (learned["seg"], trivial["seg"])
    assert trivial["det"]["map_50"] == 0.0
    assert learned["det"]["map_50"] > 0.01, learned["det"]
    assert learned["dep"]["abs_rel"] < trivial["dep"]["abs_rel"], (learned["dep"], trivial["dep"])
