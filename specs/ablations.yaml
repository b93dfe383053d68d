# The paper's ablation figure (section "Ablation Studies", fig:ablation) as ONE study: the three
# axes of guidance.yaml, offsets.yaml and injection.yaml on their mixed-training base
# (base/metaworld_mixed.yaml: one policy over the six tasks of the discriminating suite, the
# same learned task embedding for every variant, stride-4 anchors).
#
# Every variant resolves to exactly the config of its variant in those three specs, so it has
# the same run key: in a shared work directory a run trained here is cached there and back
# (`ablate run specs/guidance.yaml` after this study trains nothing; the test
# tests/ablate/spec/test_shipped_specs.py checks every run key of the three is planned here).
# A config that two specs name differently gets one name and one axis here, the paper's:
# - `ours` (the full model) is also `default` of offsets.yaml (offsets {5,10,15,20}) and
#   `bottleneck` of injection.yaml (gated FiLM at the bottleneck): the paper builds its figure
#   around the guidance axis and every other axis varies one part of this model, so it stays
#   on the guidance axis, as the method every panel is drawn against;
# - `dp3` (no trend pathway) is the baseline of all three and sits on the guidance axis too.
#
# - `dp3_matched` is a capacity control, not a paper variant: at this scale the trend pathway
#   adds +34% parameters to dp3 (2,193,316 -> 2,941,508; the paper's: +3.5%), so dp3 vs ours
#   mixes capacity with guidance. dp3_matched is dp3 with every UNet width scaled by 1.25
#   (down_dims [32, 64, 128] -> [40, 80, 160], multiples of the 8 GroupNorm groups):
#   2,989,212 parameters, +1.6% of ours. ours vs dp3_matched is the guidance at equal capacity.
#
# Budget: 16 variants x 3 seeds = 48 mixed-training runs, each the base's ~3,200 AdamW steps
# (120 epochs at stride 4, batch 64, the [32, 64, 128] UNet) and 3 evaluations of 20 episodes
# per task (120 per evaluation, reported at the last one). Measured on one core (seed 0, 20
# episodes per task): dp3 19.5 min, ours 26.5 min; the other variants cost about what ours
# does. That is ~19 CPU-hours: `ablate plan specs/ablations.yaml --design --nodes 4` estimated
# ~11 h on this 2-core machine (two runs at a time) and ~3 h on 4 such nodes (`--address`),
# from a calibration taken beside a running study (dp3 21, ours 26 min per run; its evaluation
# part assumes every episode runs to max_steps, an upper bound).
extends: base/metaworld_mixed.yaml

name: ablations
description: The paper's ablation figure at CPU scale - guidance, offsets, injection (mixed training)
seeds: [0, 1, 2]
baseline: dp3
method: ours
variants:
  # guidance construction and training (guidance.yaml)
  - {name: dp3, axis: guidance, diff: {policy: {trend: {enabled: false}}}}
  - {name: ours, axis: guidance}
  - {name: dp3_matched, axis: guidance, diff: {policy: {trend: {enabled: false}, unet: {down_dims: [40, 80, 160]}}}}
  - {name: no_gate, axis: guidance, diff: {policy: {trend: {injection: none}}}}
  - {name: diffusion_predictor, axis: guidance, diff: {policy: {trend: {predictor: diffusion}}}}
  - {name: no_input_norm, axis: guidance, diff: {policy: {trend: {input_norm: false}}}}
  - {name: no_future_loss, axis: guidance, diff: {policy: {trend: {lambda_future: 0.0}}}}
  - {name: explicit_points, axis: guidance, diff: {policy: {trend: {conditioning: explicit_points}}}}
  # future-target offsets (offsets.yaml; its `default` is `ours`)
  - {name: seven, axis: offsets, diff: {policy: {trend: {offsets: [5, 10, 15, 20, 25, 30, 35]}}}}
  - {name: short, axis: offsets, diff: {policy: {trend: {offsets: [2, 4, 6, 8]}}}}
  - {name: long, axis: offsets, diff: {policy: {trend: {offsets: [20, 30, 40, 50]}}}}
  - {name: two, axis: offsets, diff: {policy: {trend: {offsets: [5, 15]}}}}
  - {name: single_near, axis: offsets, diff: {policy: {trend: {offsets: [5]}}}}
  - {name: single_far, axis: offsets, diff: {policy: {trend: {offsets: [30]}}}}
  # where the latent modulates the UNet (injection.yaml; its `bottleneck` is `ours`)
  - {name: all_blocks, axis: injection, diff: {policy: {trend: {injection: all_blocks}}}}
  - {name: cross_attention, axis: injection, diff: {policy: {trend: {injection: cross_attention}}}}
