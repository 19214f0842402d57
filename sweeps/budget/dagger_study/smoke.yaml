# @package _global_
# sweeps/dagger_study.yaml at scale=smoke (its test): every round trains on the same windows,
# as at small, so the rounds compare at equal training windows here too (smoke's own
# max_epochs would give the larger aggregate more).
windows_budget: 128
trainer:
  max_epochs: -1
