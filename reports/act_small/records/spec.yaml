name: act_small
description: ACT vs ACT + Trend, one seed, 20 episodes per task at the last checkpoint
benchmark:
  name: metaworld
  options:
    n_points: 128
    point_cloud:
      width: 64
      height: 64
    max_demo_steps: 300
    post_success_steps: 30
tasks:
- sweep-into-v3
- disassemble-v3
- box-close-v3
- hammer-v3
- sweep-v3
- coffee-push-v3
training: mixed
seeds:
- 0
policy:
  backbone: act
  act:
    d_model: 128
    n_heads: 8
    enc_layers: 4
    dec_layers: 7
    cvae_layers: 4
    ff_dim: 800
    dropout: 0.1
    latent_dim: 32
    kl_weight: 10.0
    temporal_ensemble: false
    ensemble_k: 0.01
  encoder:
    point_hidden:
    - 64
    - 128
    - 256
    point_out_dim: 64
    state_hidden: 64
    state_out_dim: 64
  unet:
    down_dims:
    - 32
    - 64
    - 128
    kernel_size: 5
    n_groups: 8
    step_embed_dim: 128
  horizon:
    n_obs: 3
    horizon: 8
    n_action: 6
  diffusion:
    train_steps: 100
    inference_steps: 10
    beta_schedule: squaredcos_cap_v2
    prediction_type: sample
    clip_sample: true
  trend:
    enabled: true
    offsets:
    - 5
    - 10
    - 15
    - 20
    lambda_future: 1.0
    hidden_dim: 256
    latent_dim: 256
    psi_dim: 64
    predictor: mlp
    predictor_diffusion_steps: 50
    input_norm: true
    task_conditioned: true
    conditioning: latent
    injection: bottleneck
    gate_bias: -2.0
    attn_heads: 8
  task_embedding:
    n_tasks: 0
    dim: 64
  n_points: 512
  state_dim: 9
  action_dim: 4
train:
  epochs: 120
  batch_size: 64
  lr: 0.0003
  betas:
  - 0.95
  - 0.999
  weight_decay: 1.0e-06
  warmup_steps: 50
  ema_power: 0.75
  ema_max: 0.9999
  use_ema: true
  grad_clip: null
  anchor_stride: 4
  num_threads: 0
  bf16: false
  seed: 0
data:
  demos: 10
  seed: 0
eval:
  every_epochs: 120
  episodes: 20
  seeds:
  - 100000
  max_steps: 250
  n_envs: 10
  checkpoint: last
resources:
  cpus: 1.0
  gpus: 0.0
variants:
- name: act
  axis: backbone
  description: ''
  diff:
    policy:
      trend:
        enabled: false
    train: {}
    data: {}
- name: act_trend
  axis: backbone
  description: ''
  diff:
    policy: {}
    train: {}
    data: {}
baseline: act
method: act_trend
search: null
