# A trained policy as the expert (Think2Drive Sec. 4.4): `python -m drivelab.collect
# expert=checkpoint ckpt=RUN/checkpoints/last.ckpt` drives every episode with the agent the
# evaluator builds for that checkpoint (drivelab.eval.rollout.build_agent), loaded once per
# worker; the manifest's `collection.expert` records the checkpoint (path, sha256, planner,
# the scenarios it trained on), and a resumed collection must ask for the same one.
kind: checkpoint
ckpt: ${oc.select:ckpt,null}   # the command's ckpt=PATH (as python -m drivelab.evaluate takes it)
