# A small measured ACT study: specs/act.yaml's protocol (six suite tasks, mixed training, the
# full ~3,500-step CPU schedule, the same model sizes) with ONE training seed and a single
# evaluation at the last checkpoint on 20 episodes per task (120 per run), so that the two
# variants fit in under half an hour on a 2-core laptop (measured at code version 2026.12-6:
# 1,422 s of wall time, ACT 922 s and ACT + Trend 1,183 s of training, 43 s of evaluation each).
#
# With one seed per variant the seed-to-seed spread cannot be measured: the report's intervals
# use an assumed seed SD (`ablate report --seed-sd`, 10 pp by default) and say so in the caption.
# For the paper's comparison run specs/act.yaml (three seeds) on a cluster (`--address`).
extends: act.yaml

name: act_small
description: ACT vs ACT + Trend, one seed, 20 episodes per task at the last checkpoint
seeds: [0]
eval: {every_epochs: 120, episodes: 20, n_envs: 10, checkpoint: last}
