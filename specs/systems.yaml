# The paper's systems side by side (its RoboTwin, DexArt and real-robot comparisons) on the
# embedded MetaWorld suite: Diffusion Policy from 2-D images (dp), SimpleDP3, DP3, ACT, ACT +
# Trend and ours, each one mixed policy over the six tasks of base/metaworld_mixed.yaml (same
# demos, same learned task embedding, same evaluation states: 20 episodes per task).
#
# Every system is a configuration of the one policy (core_policy.variants):
# - dp: DP3's UNet and diffusion schedule over Diffusion Policy's image encoder (ResNet-18 with
#   GroupNorm and spatial softmax, core_policy/image_encoder.py) at CPU scale: stage widths
#   16-32-64-128 (DP's: 64-512) on 84 x 84 frames rendered from the point-cloud camera. The
#   benchmark renders them for every system (image_size below): rendering reads the simulator
#   and never writes it, so every system meets the same states; only dp looks at the pictures.
# - simple_dp3: DP3's simple setting (one residual block per level, one mid block, FiLM in
#   every block) at this base's widths.
# - act / act_trend: the ACT backbone at specs/act.yaml's CPU size, without and with the trend.
# RDT and pi0 are pretrained VLAs: their numbers stay imported references
# (`ablate import-results`), never trained here.
#
# The image option is part of the dataset's digest, so these runs do not share run keys with
# specs/ablations.yaml (whose dp3 and ours read a dataset without frames).
extends: base/metaworld_mixed.yaml

name: systems
description: The paper's systems side by side - DP (2-D images), SimpleDP3, DP3, ACT, ACT + Trend, ours (mixed training)
seeds: [0]
baseline: dp3
method: ours

benchmark:
  name: metaworld
  options:
    image_size: 84

variants:
  - {name: dp3, axis: system, diff: {policy: {trend: {enabled: false}}}}
  - {name: ours, axis: system}
  - name: dp
    axis: system
    diff: {policy: {trend: {enabled: false}, encoder: {observation: image, image_width: 16}}}
  - name: simple_dp3
    axis: system
    diff: {policy: {trend: {enabled: false}, unet: {blocks_per_level: 1, mid_blocks: 1}}}
  - name: act
    axis: system
    diff:
      policy:
        backbone: act
        trend: {enabled: false}
        act: &act_cpu
          {d_model: 128, n_heads: 8, enc_layers: 4, dec_layers: 7, cvae_layers: 4, ff_dim: 800,
           dropout: 0.1, latent_dim: 32, kl_weight: 10.0}
  - {name: act_trend, axis: system, diff: {policy: {backbone: act, act: *act_cpu}}}
