# @package _global_
# sweeps/tex_k2k3.yaml and tex_k3.yaml (TEX-Drive Fig. 3) at scale=small: 27 jobs (9 points x
# 3 seeds) at Table 4's budget (76,800 windows, conf/scale/small.yaml) would need about 100 min
# on 2 cores, so each point trains half of it. Other scales keep their own budget;
# windows_budget=... on the command line wins.
windows_budget: 38400
