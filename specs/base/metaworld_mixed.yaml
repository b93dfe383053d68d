# Base of the ablation studies. The paper trains every ablation variant as ONE policy over the
# whole suite (mixed training, with the same learned 64-d task embedding for every variant, DP3
# included); at CPU scale the suite is the six easy MetaWorld tasks whose target is visible in
# the point cloud. task_embedding.n_tasks is filled in from `tasks` automatically. The trend
# pathway's F_phi also takes that embedding (policy.trend.task_conditioned, on by default), so
# one shared trend encoder can tell the tasks apart, as the paper describes.
extends: metaworld_cpu.yaml

training: mixed
tasks:
  - button-press-topdown-v3
  - drawer-open-v3
  - handle-press-v3
  - door-open-v3
  - faucet-open-v3
  - window-open-v3
seeds: [0, 1, 2]
train: {epochs: 40, batch_size: 64}
eval: {every_epochs: 10, episodes: 10, checkpoint: last}
