# Think2Drive Sec. 4.4 ("Think2Drive+TCP") on drivelab's straight roads
# (docs/results-think2drive.md): the default imitation model trained on the rule-based
# expert's data and on the data the trained Dreamer collected (python -m drivelab.collect
# expert=checkpoint), the same scenarios and episode count, both driven on the same episodes.
#   make dreamer-students SCALE=small   # both collections, this sweep, the report
# The Dreamer's data holds its failed episodes too (data.source.include_failed: true for both
# students, so they differ only in the expert).
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - _self_

task_name: think2drive_students
data:
  root: ${paths.data_dir}/expert-${scale_name}-t2d-${student}   # make dreamer-students collects both
  source:
    include_failed: true
eval:
  scenarios: [main_road_merge, overtake, hard_brake, cut_in, speed_limit]
  episodes_per_scenario: 20   # the make target passes the study's per-scale count

hydra:
  sweep:
    subdir: ${student}/seed_${seed}
  sweeper:
    params:
      +student: rule,dreamer

report:
  runs: outputs/sweeps/think2drive_students-{scale}
  command: make dreamer-students SCALE={scale}
  tables:
    students:
      kind: ablation
      title: "Think2Drive+TCP on the straight roads: the default imitation model trained on the rule-based expert's data and on the Dreamer's, DS, SR and per-scenario success (%), the same evaluation episodes; mean, std and 95% CI over seeds"
      out: results/think2drive
      file: students
      digits: 1
      label_columns: [student]
      reference: {select: {student: rule}}
      metrics:
        - {column: main_road_merge, path: per_scenario.main_road_merge.success_rate, scale: 100.0}
        - {column: overtake, path: per_scenario.overtake.success_rate, scale: 100.0}
        - {column: hard_brake, path: per_scenario.hard_brake.success_rate, scale: 100.0}
        - {column: cut_in, path: per_scenario.cut_in.success_rate, scale: 100.0}
        - {column: speed_limit, path: per_scenario.speed_limit.success_rate, scale: 100.0}
      rows:
        - {select: {student: rule}, student: "trained on the rule-based expert's data"}
        # paper_*: the paper's Tab. 1 row "Think2Drive+TCP" (TCP on 200K frames of the Think2Drive
        # expert, raw sensors; CARLA, not comparable in value): DS, weighted DS, route completion
        - {select: {student: dreamer}, student: "trained on the Dreamer's data (Think2Drive+TCP)", paper: {ds: 36.40, ds_std: 12.23, wds: 29.6, wds_std: 0.2, rc: 85.88, rc_std: 8.26}}
