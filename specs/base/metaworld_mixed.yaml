# Base of the ablation studies. The paper trains every ablation variant as ONE policy over the
# whole suite (mixed training, with the same learned 64-d task embedding for every variant, DP3
# included) and keeps every fourth frame as a training-window anchor (offsets stay in original
# frames): train.anchor_stride 4. At CPU scale the suite is the discriminating one of
# metaworld_cpu.yaml (dp3 between 20% and 80% at main.yaml's budget). task_embedding.n_tasks is
# filled in from `tasks` automatically. The trend pathway's F_phi also takes that embedding
# (policy.trend.task_conditioned, on by default), so one shared trend encoder can tell the tasks
# apart, as the paper describes.
#
# Budget: main.yaml's model and lr; 120 epochs at stride 4 are ~3,500 AdamW steps over the six
# tasks (~600 per task, main.yaml's per-task runs take ~700-1,100), evaluated 3 times on 20
# episodes per task (120 per evaluation; main.yaml's count: 10 per task left a binomial SD of
# ~16 pp per task at 50% success, 20 leave ~11), reported at the last. The evaluation protocol
# is part of every run key, so it lives here, where guidance, offsets, injection, ablations.yaml
# (and act.yaml) share it and so share their runs. Several hours per study on 2 CPU cores
# (`ablate plan SPEC --design` estimates it): use `--address` for a Ray cluster, or fewer seeds
# for a first look.
extends: metaworld_cpu.yaml

training: mixed
seeds: [0, 1, 2]
policy:
  unet: {down_dims: [32, 64, 128]}
train: {epochs: 120, batch_size: 64, lr: 3.0e-4, warmup_steps: 50, anchor_stride: 4}
eval: {every_epochs: 40, episodes: 20, n_envs: 10, max_steps: 250, checkpoint: last}
