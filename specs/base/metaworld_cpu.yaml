# Shared base of the embedded MetaWorld studies, sized for a CPU (2-16 cores, no GPU).
#
# Paper protocol where the paper gives it: N=3 observation frames, H=8 predicted actions,
# n_a=6 executed from index N-1; AdamW lr 1e-4, betas (0.95, 0.999), weight decay 1e-6, cosine
# schedule, EMA weights for evaluation; future offsets {5,10,15,20}, lambda_future = 1; DDIM
# with 100 train / 10 inference steps. Everything else is a documented CPU-scale choice:
#
# - policy.unet.down_dims [64,128,256] instead of [512,1024,2048] (~6M instead of ~262M
#   parameters). At this size (batch 32, 128 points, 2 threads) a training step takes ~0.68x
#   and predict_action ~0.73-0.87x the time of DP3's public code, side by side in one process
#   (../shared/peer/side_by_side.py, 2026-12-17: 1.46-1.48x and 1.15-1.38x faster; absolute
#   times drift 20-30% between runs).
# - 128 points from a 64x64-ray depth camera (DP3 uses 512-1024 points from 128x128 renders):
#   the PointNet forward/backward dominates the step time and scales with the point count.
# - warmup 100 steps instead of 500: CPU studies train for a few thousand steps, not 100k.
# - 10 demos per task (DP3's MetaWorld setting), evaluation episodes stop at max_steps 200
#   (MetaWorld's limit is 500); studies on the suite below raise it (its experts take 55-180).
# - Demos record 30 frames after the first success (DP3 records whole 200-step episodes; 10
#   frames before 2026-12-14), so that the paper's offsets are mostly real future frames:
#   `ablate plan SPEC --design` prints the clipped fraction per variant (on this suite ~10% for
#   {5,10,15,20}, ~29% for {20,30,40,50}; 16% and 44% on the old easy six with 10 frames).
#
# Tasks: the discriminating suite. specs/probe_suite.yaml trained dp3 at main.yaml's budget on
# every medium, hard and very hard task whose goal is visible in the point cloud (seed 10,
# episodes 200000+, disjoint from the studies' own) and kept those between 20% and 80%
# (2026-12-14, 20 episodes each): sweep-into 65%, disassemble 65%, box-close 30%, hammer 25%,
# sweep 25%, coffee-push 20%. Out: assembly 100% (saturated), soccer 10%, peg-insert-side 10%,
# basketball 5%, bin-picking 5%, shelf-place 0%. A 20-episode probe is coarse (20% is 4/20):
# re-probe when the budget changes. Deep-merged into every spec that extends it; lists (tasks,
# seeds, variants) are replaced.

benchmark:
  name: metaworld
  options:
    n_points: 128
    point_cloud: {width: 64, height: 64}
    max_demo_steps: 300
    post_success_steps: 30  # frames recorded after the first success (see the note above)

tasks: [sweep-into-v3, disassemble-v3, box-close-v3, hammer-v3, sweep-v3, coffee-push-v3]
training: per_task
seeds: [0, 1, 2]

policy:
  unet: {down_dims: [64, 128, 256], kernel_size: 5, n_groups: 8}
  horizon: {n_obs: 3, horizon: 8, n_action: 6}
  diffusion: {train_steps: 100, inference_steps: 10}
  trend: {offsets: [5, 10, 15, 20], lambda_future: 1.0}

train:
  epochs: 60
  batch_size: 64
  lr: 1.0e-4
  betas: [0.95, 0.999]
  weight_decay: 1.0e-6
  warmup_steps: 100
  use_ema: true

data: {demos: 10, seed: 0}

eval:
  every_epochs: 10
  episodes: 10
  seeds: [100000]
  max_steps: 200
  n_envs: 10
  checkpoint: best_k_mean:5  # DP3's rule: mean of the 5 best evaluations

resources: {cpus: 1, gpus: 0}

baseline: dp3
method: ours
