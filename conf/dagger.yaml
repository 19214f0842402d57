# python -m drivelab.dagger (make dagger): DAgger rounds over the train config
# (drivelab.commands.dagger, docs/dagger.md). Round 0 is the offline pipeline run; each later
# round rolls the previous student out with the expert mixed in (β), labels the plan steps
# with the expert's shadow rollouts and retrains on the aggregate.
defaults:
  - train
  - _self_

task_name: dagger
dagger:
  name: null              # the run's folder, <paths.log_dir>/dagger/<name> (null:
                          # <scale>-<experiment>-seed<seed>); the same command resumes there
  dir: null               # or the run's folder itself (a study: each job's own folder)
  rounds: 2               # R >= 1: rounds 1..R after the offline round 0
  beta:                   # the expert's share of the driving, per round
    decay: 0.5            # β_r = decay^r (Ross et al. 2011 Sec. 3; β_0 = 1: the offline data)
    values: null          # or β_1..β_R explicitly, each in [0, 1]
  retrain: finetune       # finetune: from the previous round's last.ckpt | scratch
  windows_budget: null    # training windows of each round >= 1 (null: windows_budget, as round 0)
  episodes_per_scenario: {smoke: 1, small: 6, paper: 30}  # student episodes per round
  scenarios: null         # null: the whole suite
  first_seed: 200000      # round r drives seeds first_seed + (r-1) * seeds_per_round + i: never
  seeds_per_round: 1000   # the offline (collect) or evaluation seeds (checked)
  plan_every: ${eval.plan_every}  # the student plans and the expert labels every 5 steps (2 Hz)
  max_steps: null         # cap on an episode's control steps (null: the scenario's time limit)
  randomize: null         # randomised traffic (docs/randomize.md: declared | a fraction in (0, 1] |
                          # {scenario: {key: [lo, hi]}}) for the student rollouts and the offline
                          # data, then collected into <data.root>-randomized; null: default traffic
