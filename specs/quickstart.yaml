# yaml-language-server: $schema=spec.schema.json
# First study: DP3 vs DP3 + Movement Trend Guidance on two easy MetaWorld tasks, one seed.
# Sized to finish in about 10 minutes on 2 CPU cores (2 runs in parallel, 1 core each) and
# still show learning: the loss falls within the first epochs and success is evaluated 3 times.
#   ablate run specs/quickstart.yaml && ablate report specs/quickstart.yaml --figure
extends: base/metaworld_cpu.yaml

name: quickstart
description: DP3 vs Ours on drawer-open and button-press-topdown (CPU quickstart, 1 seed)
tasks: [drawer-open-v3, button-press-topdown-v3]
benchmark:
  # 10 frames after the first success (the base records 30 for the offset studies): shorter
  # demos, a faster first run; 14% of the default offsets' targets are clipped (plan --design).
  options: {post_success_steps: 10}
seeds: [0]
policy:
  unet: {down_dims: [32, 64, 128]}   # ~2.7M parameters: a quick, small model
train:
  epochs: 18
  batch_size: 32
  lr: 3.0e-4        # a short schedule: 3x the paper's 1e-4 to make progress visible in minutes
  warmup_steps: 50
data: {demos: 10}
eval:
  every_epochs: 6
  episodes: 5
  n_envs: 5
  max_steps: 150
  checkpoint: last
variants:
  - {name: dp3, axis: guidance, diff: {policy: {trend: {enabled: false}}}}
  - {name: ours, axis: guidance}
