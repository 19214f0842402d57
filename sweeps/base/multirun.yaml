# @package _global_
# What every study in sweeps/ shares (each names a base of sweeps/base/ in its defaults list,
# after the command's config: train or rl): a multirun, one job per core through Hydra's
# joblib launcher (conf/hydra/launcher/joblib_cores.yaml; hydra/launcher=slurm, ray_cluster,
# ... on the command line replaces it whole), one torch thread per job since the jobs share
# the cores.
defaults:
  - override /hydra/launcher: joblib_cores

torch_threads: 1

hydra:
  mode: MULTIRUN
