# @package _global_
# A study of imitation jobs (python -m drivelab.pipeline: train, then drive the suite), one
# job per core: everything runs in the job's own process.
defaults:
  - study

workers: 1           # closed-loop episodes in the job's own process
data:
  num_workers: 0     # windows load in the job's own process (DataLoader workers cannot start
                     # inside joblib's loky workers; one job per core already fills the machine)
collect:
  in_pipeline: false # the make target collects once before the sweep: jobs never race on it
eval:
  references: false  # the reference rows are driven once per study (the make target's references/)
  gifs_per_scenario: 0
