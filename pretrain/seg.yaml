# One head: the DeepLab segmentation head (mIoU).
# With --backbone runs/pretrain/all-.../backbone.pt the head trains on that frozen backbone (so it pairs with the
# other heads trained on it); without, the backbone trains too.
defaults: [one_head]
experiment: pretrain-seg
heads:
  # median frequency balancing (SegNet): objects fill ~10-20% of ProcRoom frames, background the rest
  seg: {aspp_channels: 256, class_weighting: median_frequency}
