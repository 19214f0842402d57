# @package _global_
# drivelab's own default model, named (CNN encoder, current frame only, MLP planner): the
# config exactly as composed with no experiment but for its runs' folder, for studies that
# sweep over experiments beside it (sweeps/dagger_study.yaml).
task_name: plain
