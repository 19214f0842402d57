# The privileged rule-based expert (drivelab.sim.expert.make_expert): the default of
# `python -m drivelab.collect`. Its manifest records no `collection.expert` (the datasets
# made before experts were a choice read the same).
kind: rule
