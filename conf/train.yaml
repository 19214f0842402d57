# drivelab's main config: `python -m drivelab.train [overrides]` (see README.md).
# Order: scale sets sizes; experiment (last, as conf/rl.yaml and lightning-hydra-template) wins
# over it, so an experiment that sets a size (its batch size, a budget) keeps it at every scale.
defaults:
  - _self_
  - data: expert        # data=synthetic: test data generated in code
  - model: default
  - trainer: default
  - callbacks: default
  - logger: default
  - paths: default
  - hydra: default
  - collect: default
  - eval: default
  - controller: pid
  - scale: small
  - experiment: null   # last: an experiment wins over the scale

task_name: train
seed: 0
# training length in windows seen (trainer.max_steps = windows_budget / data.batch_size, so a
# batch-size change keeps the windows); null: trainer.max_epochs alone decides (scale files)
windows_budget: null
# torch intra-op threads per run (null: torch's default, all cores). Sweeps set 1 per job.
torch_threads: null
# pick up checkpoints/last.ckpt in the run dir, so a killed job started again resumes
resume: true
# worker processes for collection and closed-loop evaluation (default: the machine's cores)
workers: ${drivelab_cpus:}
# Plugin config folders (entry-point group drivelab.conf) join hydra.searchpath through
# drivelab's CLI (drivelab/config/tree.py: with_plugin_searchpath), for editable and wheel installs.
