# @package _global_
# A study with its own sweep dir: outputs/sweeps/<task_name>-<scale>/, where
# `python -m drivelab.report sweeps/<study>.yaml` finds its runs (report.runs) and a re-run
# finds the jobs that finished. The study sets hydra.sweep.subdir: one folder per swept point.
defaults:
  - multirun

hydra:
  sweep:
    dir: ${oc.env:DRIVELAB_ROOT,.}/outputs/sweeps/${task_name}-${scale_name}
