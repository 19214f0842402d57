# @package _global_
# Without scenario sampling: every scenario equally often, whatever the policy fails.
defaults:
  - all
env:
  scenario_sampling: uniform
