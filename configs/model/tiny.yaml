# A small policy for tests and the CPU demo (resnet18 trunk, narrower layers).
backbone: resnet18
fused_channels: 32
target_channels: 16
joint_channels: 32
lstm_input_size: 128
hidden_size: 128
