# Expert demonstrations (python -m drivelab.collect): episodes per scenario come from scale.
scenarios: null            # null: every scenario of drivelab.sim.suite.SCENARIOS
episodes_per_scenario: 20
first_seed: 0              # training seeds are first_seed .. first_seed + n - 1
val_fraction: 0.05         # per scenario, by episode (Bench2Drive's 950/50 mix)
recorder:
  image_size: ${data.spec.image_size}
  neighbours: 8
