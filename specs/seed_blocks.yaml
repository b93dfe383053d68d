# The seed-block measurement (issue: seed as a block): four variants of the ablation study at
# seeds 0-2 on its mixed base, to measure how much of the seed-to-seed spread the variants of
# one seed share. dp3 and ours, and two variants parameter-identical to ours (no_future_loss:
# the same modules with lambda_future = 0; short: four offsets {2,4,6,8} like the default's
# four), so that common random numbers reach every module they can.
#
# Every run here is a run of specs/ablations.yaml (the same resolved config, hence run key): in
# one work directory, or after `ablate import` of these records, `ablate run
# specs/ablations.yaml` copies them instead of training them again.
# 12 runs, ~5 CPU-hours on this 2-core machine (dp3 ~20 min, the others ~27 min each).
extends: ablations.yaml

name: seed_blocks
description: Seed blocks - dp3, ours, no_future_loss, short at seeds 0-2 on the ablation study's mixed base
variants:
  - {name: dp3, axis: guidance, diff: {policy: {trend: {enabled: false}}}}
  - {name: ours, axis: guidance}
  - {name: no_future_loss, axis: guidance, diff: {policy: {trend: {lambda_future: 0.0}}}}
  - {name: short, axis: offsets, diff: {policy: {trend: {offsets: [2, 4, 6, 8]}}}}
