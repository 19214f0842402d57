# @package _global_
# sweeps/byol_table4.yaml at scale=small: 12 jobs of ~3 frames per window (collection noise
# drops 2 of 3 windows, their frames carry the recurrent state), so each trains 51,200
# windows (800 steps of 64), 2/3 of the other studies' budget (conf/scale/small.yaml), and the
# study fits 90 min on 2 cores. Other scales keep their own budget; windows_budget=... on the
# command line wins.
windows_budget: 51200
