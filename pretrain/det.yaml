# One head: the R-FCN detection head (mAP@0.5, mAP@[.5:.95]).
# With --backbone runs/pretrain/all-.../backbone.pt the head trains on that frozen backbone (so it pairs with the
# other heads trained on it); without, the backbone trains too.
defaults: [one_head]
experiment: pretrain-det
heads:
  det: {anchor_sizes_px: [24, 48, 96]}
