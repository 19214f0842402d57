"""The template's scenarios as ``drivelab.scenarios`` entry points: described, not built.

Reading a spec imports neither highway-env nor the env class (``entry_point`` is a string),
so listing the suite stays cheap; ``order`` puts it after drivelab's own nine (0-8).
"""

from __future__ import annotations

from drivelab.sim.spec import ScenarioSpec

TEMPLATE_FOLLOW = ScenarioSpec(
    env_id="plugintemplate/TemplateFollow-v0",
    entry_point="drivelab_plugin_template.scenario:TemplateFollowEnv",
    ability="emergency_brake",
    expert="template_follower",  # a name in drivelab.experts (this package's, below)
    suite=True,  # part of the default suite: collect and evaluate run it with the others
)
