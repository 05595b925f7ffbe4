# The three paper modalities; fusion input channels are summed from the heads, never set here.
names: [det, seg, dep]
pretrained: null
train_trunk: false
