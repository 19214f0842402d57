"""drivelab-highway: highway-env's own ``highway-fast-v0`` as drivelab's scenario ``highway_fast``.

The scenario (:mod:`drivelab_highway.env`), its ``drivelab.scenarios`` entry point
(:mod:`drivelab_highway.specs`) and the ``env=highway_fast`` RL config (``conf/env``).
"""
