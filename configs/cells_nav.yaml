# configs/gt_nav.yaml's policy (the ground-truth-perception bound) on learned input: the cells head's prediction of
# the bound's per-cell map (class fractions, mean and nearest depth) from the RGB frame, through the pretrained
# backbone. The policy fuses the cells head's embedding alone (model.fuse_backbone and model.embed_norm off, as in
# gt_nav), which is that predicted map in the bound's channel order and units; the policy fine-tunes the head's
# last pointwise conv (its policy_parameters), as with every head.
#   mvfm rl fit --config configs/cells_nav.yaml --pretrained runs/cells/pretrain/latest.json
defaults: [gt_nav]
env:
  options: {ground_truth_frames: false}   # the normal RGB frames (a file cannot drop a key its defaults set)
model:
  backbone: resnet18
heads:
  names: [cells]
