# @package _global_
# sweeps/think2drive_steps.yaml at scale=small (the 2-core CPU reproduction): the largest
# budget, 20k env steps, so the grid is 5k, 10k, 20k. 20k is about what the Dreamer reaches in
# Tab. 1's 30 minutes (19,425 env steps, the mean of its 3 seeds; docs/results-think2drive.md),
# so the last point is Tab. 1's Dreamer experience; SAC collected 7.2x that in the same wall
# clock. Cost: ~3.5 hours on 2 cores (sweeps/think2drive_steps.yaml says how).
steps_max: 20000
