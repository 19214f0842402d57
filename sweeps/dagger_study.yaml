# DAgger against offline imitation (docs/dagger.md): TEX-Drive and drivelab's default model,
# 3 seeds each, in default and in randomised traffic (dagger.randomize=declared: the offline
# data and the rollouts, docs/randomize.md); every job is one DAgger run (python -m drivelab.dagger): round 0 = the offline
# model, rounds 1..R = DAgger, each round's student trained from scratch on the same windows
# budget (equal training windows by construction), its expert-labelled frames in result.json.
#   make dagger-study SCALE=small        # = collect, references, the sweep, the report
#   python -m drivelab.dagger --config-dir sweeps --config-name dagger_study scale=small
#   python -m drivelab.report sweeps/dagger_study.yaml --scale small
# What is shrunk to fit 3 hours on 2 cores at small: 2 DAgger rounds of 4 student episodes per
# scenario (the rollouts), and half the offline training windows per round (38,400:
# sweeps/budget/dagger_study/small.yaml).
defaults:
  - dagger
  - base/imitation
  - optional budget/dagger_study: ${scale}  # its per-scale budget (sweeps/budget/dagger_study/)
  - _self_

task_name: dagger_study
dagger:
  dir: ${hydra:runtime.output_dir}   # the job's own folder (result.json, rounds)
  rounds: 2
  retrain: scratch
  episodes_per_scenario: {smoke: 1, small: 4, paper: 30}

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/traffic_${dagger.randomize}/seed_${seed}
  sweeper:
    params:
      experiment: tex_drive,plain
      dagger.randomize: null,declared   # default traffic | randomised (offline data and rollouts)
      seed: 0,1,2

report:
  runs: outputs/sweeps/dagger_study-{scale}
  command: make dagger-study SCALE={scale}
  tables:
    tex_drive:
      kind: ablation
      title: "DAgger against offline imitation, TEX-Drive (DS, SR %, Multi-Ability %; mean, std, 95% CI over seeds)"
      out: results/dagger_study
      file: tex_drive
      label_columns: [data]
      metrics:  # what trained the row's students (result.json): at equal windows, the labels differ
        - {column: expert_labelled_frames, path: labelled_frames}
        - {column: train_windows, path: train_windows}
      reference: {experiment: tex_drive, select: {dagger.randomize: "null"}}
      rows:
        - {experiment: tex_drive, select: {dagger.randomize: "null"}, label: "offline", data: "offline (round 0)"}
        - {experiment: tex_drive, select: {dagger.randomize: declared}, label: "offline + randomised traffic", data: "offline + randomised traffic"}
        - {experiment: tex_drive, select: {dagger.randomize: "null"}, variant: round_1, label: "DAgger round 1", data: "DAgger round 1"}
        - {experiment: tex_drive, select: {dagger.randomize: "null"}, variant: round_2, label: "DAgger round 2", data: "DAgger round 2"}
        - {experiment: tex_drive, select: {dagger.randomize: declared}, variant: round_2, label: "DAgger + randomised traffic", data: "DAgger round 2 + randomised traffic"}
    plain:
      kind: ablation
      title: "DAgger against offline imitation, drivelab's default model (DS, SR %, Multi-Ability %; mean, std, 95% CI over seeds)"
      out: results/dagger_study
      file: plain
      label_columns: [data]
      metrics:  # what trained the row's students (result.json): at equal windows, the labels differ
        - {column: expert_labelled_frames, path: labelled_frames}
        - {column: train_windows, path: train_windows}
      reference: {experiment: plain, select: {dagger.randomize: "null"}}
      rows:
        - {experiment: plain, select: {dagger.randomize: "null"}, label: "offline", data: "offline (round 0)"}
        - {experiment: plain, select: {dagger.randomize: declared}, label: "offline + randomised traffic", data: "offline + randomised traffic"}
        - {experiment: plain, select: {dagger.randomize: "null"}, variant: round_1, label: "DAgger round 1", data: "DAgger round 1"}
        - {experiment: plain, select: {dagger.randomize: "null"}, variant: round_2, label: "DAgger round 2", data: "DAgger round 2"}
        - {experiment: plain, select: {dagger.randomize: declared}, variant: round_2, label: "DAgger + randomised traffic", data: "DAgger round 2 + randomised traffic"}
    tex_drive_abilities:
      kind: abilities
      title: "DAgger against offline imitation, TEX-Drive: success rate per ability (%) and their mean"
      out: results/dagger_study
      file: tex_drive_abilities
      label_columns: [data]
      rows:
        - {experiment: tex_drive, select: {dagger.randomize: "null"}, data: "offline (round 0)"}
        - {experiment: tex_drive, select: {dagger.randomize: declared}, data: "offline + randomised traffic"}
        - {experiment: tex_drive, select: {dagger.randomize: "null"}, variant: round_1, data: "DAgger round 1"}
        - {experiment: tex_drive, select: {dagger.randomize: "null"}, variant: round_2, data: "DAgger round 2"}
        - {experiment: tex_drive, select: {dagger.randomize: declared}, variant: round_2, data: "DAgger round 2 + randomised traffic"}
    plain_abilities:
      kind: abilities
      title: "DAgger against offline imitation, drivelab's default model: success rate per ability (%) and their mean"
      out: results/dagger_study
      file: plain_abilities
      label_columns: [data]
      rows:
        - {experiment: plain, select: {dagger.randomize: "null"}, data: "offline (round 0)"}
        - {experiment: plain, select: {dagger.randomize: declared}, data: "offline + randomised traffic"}
        - {experiment: plain, select: {dagger.randomize: "null"}, variant: round_1, data: "DAgger round 1"}
        - {experiment: plain, select: {dagger.randomize: "null"}, variant: round_2, data: "DAgger round 2"}
        - {experiment: plain, select: {dagger.randomize: declared}, variant: round_2, data: "DAgger round 2 + randomised traffic"}
