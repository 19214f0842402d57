# @package _global_
# sweeps/dagger_study.yaml at scale=small: 6 DAgger runs of 3 rounds each, every round a
# training from scratch, would need about 6 h on 2 cores at Table 4's budget (76,800 windows,
# conf/scale/small.yaml), so each round trains half of it. Other scales keep their own budget;
# windows_budget=... on the command line wins.
windows_budget: 38400
