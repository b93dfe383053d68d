"""What every spec field means: units, what it changes, where it comes from.

Keyed by the field's path in a spec file (``variants[]`` for each item of a list). The JSON
Schema (`ablate schema`) and the field reference of docs/specs.md are built from this table
and the models' own constraints (type, default, range); whether a field is part of the run key
is added by ablate.spec.schema, never spelled here. Fields whose model already carries a
``description`` (data.demos, eval.record.episodes...) keep it; this table fills the rest. The
policy's fields live in core_policy/config.py, whose source is hashed into every run's numerics
digest: their descriptions are written here so that documenting a field never changes it.

A test fails when a field of the models has no description here or in its model, or when this
table names a field that does not exist (tests/ablate/spec/test_schema.py).
"""

from __future__ import annotations

FIELD_DOCS: dict[str, str] = {
    # --- the study
    "name": "The study's name: its MLflow experiment, report folder (reports/<name>/) and "
    "lock. Letters, digits, '_', '-', '.'.",
    "description": "One line shown in `ablate status` and on the study's parent run.",
    "benchmark": "Where demonstrations and evaluation episodes come from.",
    "benchmark.name": "A registered benchmark: metaworld (embedded MetaWorld, the default), "
    "zarr (a DP3-layout dataset on disk) or one a package registers (docs/benchmarks.md).",
    "benchmark.options": "The benchmark's own options (camera, point count, dataset path...); "
    "see `ablate benchmarks` and docs/benchmarks.md.",
    "tasks": "The benchmark's tasks the study trains and evaluates on.",
    "training": "per_task: one policy per task; mixed: one policy over all tasks with a "
    "learned task embedding (the paper's mixed training).",
    "seeds": "Training seeds; each variant trains once per seed (and task, per task). "
    "Variants of one seed share their data order, initial weights and draws (seed blocks).",
    "policy": "The policy every variant starts from (core_policy.config.PolicyConfig).",
    "train": "Optimisation settings of every run (core_policy.config.TrainConfig).",
    "data": "The demonstrations every run trains on.",
    "eval": "How every run is evaluated: study-wide, so comparisons stay paired.",
    "resources": "What one run asks the Ray scheduler for.",
    "variants": "The variants: each a name, an axis (a panel of the figure) and a diff over "
    "the study's base config.",
    "baseline": "The variant every Δ of the baseline column is measured against (dp3).",
    "method": "The proposed method (ours): the variant the ablation Δs are measured against.",
    "search": "Hyper-parameter search for `ablate tune` (Optuna); ignored by `ablate run`.",
    # --- policy
    "policy.backbone": "The action generator: unet (DP3's conditional diffusion UNet) or act "
    "(ACT's CVAE transformer). Encoders, task embedding and trend pathway are shared.",
    "policy.act": "ACT's sizes (read only when backbone is act).",
    "policy.act.d_model": "Transformer width.",
    "policy.act.n_heads": "Attention heads; must divide d_model.",
    "policy.act.enc_layers": "Transformer encoder layers.",
    "policy.act.dec_layers": "Transformer decoder layers.",
    "policy.act.cvae_layers": "Layers of the CVAE's style encoder (training only).",
    "policy.act.ff_dim": "Feed-forward width of every transformer layer.",
    "policy.act.dropout": "Dropout probability in the transformer layers.",
    "policy.act.latent_dim": "Size of the CVAE's style latent z (0 at inference).",
    "policy.act.kl_weight": "Weight of the KL term in ACT's loss.",
    "policy.act.temporal_ensemble": "Query every step and average the overlapping chunks' "
    "predictions (ACT's temporal ensembling); needs horizon.n_action 1.",
    "policy.act.ensemble_k": "Temporal ensembling weight exp(-k i), i = 0 the oldest chunk.",
    "policy.encoder": "DP3's observation encoder: a PointNet over xyz and an MLP over the state.",
    "policy.encoder.point_hidden": "Widths of the PointNet's per-point layers.",
    "policy.encoder.point_out_dim": "Point-cloud feature size per frame (after max-pooling).",
    "policy.encoder.state_hidden": "Hidden width of the state MLP.",
    "policy.encoder.state_out_dim": "State feature size per frame.",
    "policy.encoder.observation": (
        "What the frame encoder sees: point_cloud (DP3's PointNet) or image (Diffusion "
        "Policy's ResNet-18 with GroupNorm and spatial softmax, over the benchmark's rendered "
        "frames: MetaWorld needs benchmark option image_size)."
    ),
    "policy.encoder.image_width": (
        "Image encoder: width of the ResNet-18's first stage (stages x1, x2, x4, x8; DP's is 64)."
    ),
    "policy.encoder.image_keypoints": "Image encoder: keypoints of the spatial-softmax pool.",
    "policy.unet": "DP3's ConditionalUnet1D over the action horizon.",
    "policy.unet.down_dims": "Channel width of each level; the last is the bottleneck. Every "
    "entry divisible by n_groups; the horizon by 2**(levels-1).",
    "policy.unet.kernel_size": "Temporal convolution kernel (odd, keeps the horizon).",
    "policy.unet.n_groups": "GroupNorm groups of every convolution block.",
    "policy.unet.step_embed_dim": "Size of the diffusion timestep's sinusoidal embedding (even).",
    "policy.unet.blocks_per_level": "Residual blocks per down/up level (SimpleDP3: 1).",
    "policy.unet.mid_blocks": "Residual blocks at the bottleneck (SimpleDP3: 1).",
    "policy.unet.condition_type": "film: per-channel scale and bias from the condition; add: a "
    "per-channel bias only.",
    "policy.unet.use_down_condition": "Condition the down levels' blocks.",
    "policy.unet.use_mid_condition": "Condition the bottleneck's blocks.",
    "policy.unet.use_up_condition": "Condition the up levels' blocks.",
    "policy.horizon": "Observation window, prediction horizon and executed actions, in frames.",
    "policy.horizon.n_obs": "Observation frames the policy sees (N).",
    "policy.horizon.horizon": "Actions predicted per call (H).",
    "policy.horizon.n_action": "Actions executed per call, from index N-1 (receding horizon).",
    "policy.diffusion": "Noise schedule (diffusers' DDPM for training, DDIM for sampling).",
    "policy.diffusion.train_steps": "Diffusion timesteps of the training schedule.",
    "policy.diffusion.inference_steps": "DDIM steps per predict_action (at most train_steps).",
    "policy.diffusion.beta_schedule": "The noise schedule's betas.",
    "policy.diffusion.prediction_type": "What the denoiser predicts: the clean sample (DP3) or "
    "the noise (epsilon).",
    "policy.diffusion.clip_sample": "Clip denoised samples to [-1, 1] (the normalized range).",
    "policy.trend": "Movement Trend Guidance (paper, Method): the future-supervised latent "
    "z_t and its injection into the UNet.",
    "policy.trend.enabled": "Build the trend pathway; false is the DP3 baseline.",
    "policy.trend.offsets": "Future frames (k) whose gripper targets supervise z_t; sorted, "
    "distinct, positive. Targets past an episode's end clip to its last frame.",
    "policy.trend.lambda_future": "Weight of the future-target loss (0: z_t unsupervised, the "
    "no_future_loss ablation).",
    "policy.trend.hidden_dim": "Hidden width of F_phi (the trend encoder's MLP).",
    "policy.trend.latent_dim": "Size of the trend latent z_t.",
    "policy.trend.psi_dim": "Size of the guidance u_t = psi(z_t).",
    "policy.trend.predictor": "The future-target head G_omega: mlp (regression, the default) "
    "or diffusion (a small conditional denoiser, same parameter count).",
    "policy.trend.predictor_diffusion_steps": "Timesteps of the diffusion predictor.",
    "policy.trend.input_norm": "Feed the trend encoder normalized observations (false: raw).",
    "policy.trend.task_conditioned": "In mixed training, the task embedding also enters F_phi.",
    "policy.trend.conditioning": "latent: guide with z_t (the method); explicit_points: guide "
    "with the decoded future targets instead.",
    "policy.trend.injection": "Where u_t modulates the UNet besides the early fusion: "
    "bottleneck (gated FiLM after the mid blocks, the paper's), all_blocks, cross_attention "
    "or none.",
    "policy.trend.gate_bias": "Initial bias of the FiLM gate (negative: the branch starts "
    "nearly closed; sigmoid(-2) = 0.12).",
    "policy.trend.attn_heads": "Heads of the cross_attention injection; must divide the "
    "bottleneck width.",
    "policy.task_embedding": "Learned task embedding for mixed training (set by training: mixed).",
    "policy.task_embedding.n_tasks": "Tasks embedded (0: none; mixed training sets it).",
    "policy.task_embedding.dim": "Size of the task embedding.",
    "policy.n_points": "Points per observation cloud (farthest-point sampled).",
    "policy.state_dim": "Proprioceptive state size (set from the benchmark).",
    "policy.action_dim": "Action size (set from the benchmark).",
    "policy.fast_kernels": "CPU GEMM convolutions and the critical-point PointNet backward "
    "(false: torch's plain kernels; other rounding, so another run key).",
    # --- train
    "train.epochs": "Passes over the demonstration windows.",
    "train.batch_size": "Windows per optimisation step.",
    "train.lr": "AdamW learning rate (cosine schedule after warmup).",
    "train.betas": "AdamW's (beta1, beta2).",
    "train.weight_decay": "AdamW weight decay.",
    "train.warmup_steps": "Linear warmup steps of the learning rate.",
    "train.ema_power": "Power of the EMA's warmup (decay = 1 - (1 + step)^-power).",
    "train.ema_max": "Highest EMA decay.",
    "train.use_ema": "Evaluate the EMA weights (DP3's default) instead of the live ones.",
    "train.grad_clip": "Gradient-norm clip (0: none).",
    "train.anchor_stride": "Keep every k-th window start (the paper's stride-4 anchors); "
    "each window stays contiguous.",
    "train.num_threads": "torch threads of a run (set from resources.cpus).",
    "train.bf16": "bfloat16 autocast of the training step (older spelling of precision bf16).",
    "train.seed": "Set per run from the study's seeds.",
    "train.precision": "fp32, or bf16 autocast of the training step (meant for CUDA).",
    # --- eval
    "eval.every_epochs": "Evaluate every N epochs, and at the last.",
    "eval.episodes": "Episodes per task, per evaluation seed.",
    "eval.seeds": "First episode seed of each evaluation block (episode i of seed s uses "
    "s + i): the same initial states for every run.",
    "eval.max_steps": "Environment steps before an episode counts as a failure.",
    "eval.n_envs": "Environments stepped in lockstep (batched predict_action).",
    "eval.checkpoint": "Which evaluation a run reports: last, epoch:N or best_k_mean:K (DP3's "
    "mean of the K best). A reporting rule, so never part of the run key.",
    "eval.record": "Rollout videos of evaluated episodes (watching only).",
    "eval.record.when": "Record at the last evaluation only, or at every one.",
    # --- resources
    "resources.cpus": "CPUs one run asks Ray for; torch uses int(cpus) threads.",
    "resources.gpus": "GPUs one run asks Ray for (a fraction shares one GPU).",
    # --- variants
    "variants[].name": "The variant's name: its column, run names and legend entry.",
    "variants[].axis": "The panel (family) the variant belongs to; intervals are "
    "family-adjusted within it.",
    "variants[].description": "What the variant tests, in the report's changes table.",
    "variants[].diff": "Keys merged over the study's base config (nested dicts merge, lists "
    "and scalars replace).",
    "variants[].diff.policy": "Policy keys this variant changes.",
    "variants[].diff.train": "Training keys this variant changes.",
    "variants[].diff.data": "Data keys this variant changes.",
    # --- search
    "search.base_variant": "The variant whose config every trial starts from.",
    "search.trials": "Trials to run in all (finished trials count on resume).",
    "search.direction": "Maximize or minimize the objective.",
    "search.objective": "success (the checkpoint rule's success) or a logged metric.",
    "search.metric": "The metric for objective: metric (its latest value per run).",
    "search.sampler": "Optuna's sampler.",
    "search.sampler.name": "tpe, random or grid.",
    "search.sampler.seed": "The sampler's seed (trials are reproducible).",
    "search.sampler.n_startup_trials": "Random trials before TPE starts modelling.",
    "search.pruner": "Optuna's pruner (stops poor trials early).",
    "search.pruner.name": "median or none.",
    "search.pruner.warmup_evals": "Evaluations of a trial before it may be pruned.",
    "search.pruner.startup_trials": "Trials that finish before any is pruned.",
    "search.space": "Key path -> range (float, int) or choices (categorical).",
    "search.eval_seeds": "Evaluation seeds of the trials (default: other than the study's, "
    "so the final comparison is not tuned on its own episodes).",
    # --- keys read before validation
    "extends": "A base spec (or a list of them) this file's keys are merged over, relative to "
    "this file; within its folder tree and the shipped specs/.",
    "sweeps": "Variants generated from key paths and their values (docs/howto-sweep.md).",
    "sweeps[].axis": "The axis (panel) of the generated variants.",
    "sweeps[].path": "The key path the sweep sets (e.g. policy.trend.gate_bias).",
    "sweeps[].values": "The values it takes: one variant each, named <axis>-<value>.",
    "sweeps[].product": "Two {path, values} dimensions: one variant per combination.",
    "sweeps[].product[].path": "One dimension's key path.",
    "sweeps[].product[].values": "One dimension's values.",
    "sweeps[].description": "What the sweep tests (each generated variant's description).",
}
