# The cells head (plugins/mvfm-head-cells: per stride-16 cell the class fractions, the mean and the nearest depth,
# the ground-truth backbone's f_im) with its backbone, on pretrain/nav.yaml's data, backbone and schedule: every
# train floor plan at 64x64, held out on the 16 val plans; resnet18 to conv4, 256-ch f_im, 4,000 steps of 32.
#   mvfm pretrain cells --recipe pretrain/cells.yaml --runs-dir runs/cells
defaults: [nav]
experiment: pretrain-cells
heads:
  cells: {}
