# python -m drivelab.robustness ckpt=PATH [agent=...] [shifts=[dense,fast_npcs,short_gaps]]
#   [scale=...]: the evaluation config (conf/evaluate.yaml) driven on the default suite and
#   on each shifted suite (conf/robustness/<shift>.yaml: eval.env_overrides of its own).
defaults:
  - evaluate
  - /drivelab_schema/robustness@robustness  # its typed schema (drivelab.config.schema)
  - _self_

task_name: robustness
shifts: [dense, fast_npcs, short_gaps]  # names of conf/robustness/*.yaml (or paths of such files)
robustness:
  expert: true        # also drive the expert on every suite: it shows a suite is solvable
  expert_min_ds: 90.0 # the table warns where the expert's DS on a suite is below this
  level: 0.95         # the t-intervals of the paired gaps
eval:
  gifs_per_scenario: 0  # no GIFs: 4 suites x 2 agents of them would cost more than the driving
