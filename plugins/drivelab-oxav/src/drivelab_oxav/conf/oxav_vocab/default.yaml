# @package vocab
# python -m drivelab_oxav.vocab [data.root=DIR] [vocab.k=20] [vocab.method=fps|kmeans]: DiffusionLTF's
# trajectory vocabulary from the training split's future trajectories, written next to the
# dataset (<root>/vocab/<method>-k<K>.npz + .json with its sha256 and the dataset fingerprint).
k: ${oc.select:model.planner.num_anchors,20}  # anchors K (default: the planner's num_anchors)
method: fps           # fps (the paper: furthest point sampling) | kmeans (DiffusionDrive)
seed: 0
max_trajectories: 20000  # a seeded subset of the train futures (FPS is O(K M))
out: null             # null: <data.root>/vocab/<method>-k<K>.npz
force: false          # rebuild even when an up-to-date file exists
