"""Hydra config folders of drivelab-highway (on the search path: the drivelab.conf entry
point).
"""
