# One head: the monodepth depth head, supervised on rendered depth (AbsRel, RMSE, delta<1.25); for the stereo
# self-supervised mode set heads.dep.mode=stereo and data.stereo_baseline_m=0.1.
# With --backbone runs/pretrain/all-.../backbone.pt the head trains on that frozen backbone (so it pairs with the
# other heads trained on it); without, the backbone trains too.
defaults: [one_head]
experiment: pretrain-dep
heads:
  dep: {mode: supervised}
