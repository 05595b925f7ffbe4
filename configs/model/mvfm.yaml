# The paper's model (Algorithm 1): ResNet-50 backbone at stride 16, 1024-ch f_im, LSTM 512.
backbone: resnet50
backbone_channels: 1024
train_backbone: false
fused_channels: 64
target_embedding: true
glove_path: null
target_channels: 64
action_channels: 10
joint_channels: 64
lstm_input_size: 512
hidden_size: 512
