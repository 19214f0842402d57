# Denser traffic: more NPCs (or NPCs arriving more often) in every scenario of the default
# suite with a vehicle-count or spawn-rate key (python -m drivelab.robustness shifts=[dense]).
# Each key is a highway-env default_config() key of the scenario (src/drivelab/sim/scenarios/),
# applied through eval.env_overrides for the evaluation only; the comment gives its default.
description: denser traffic (more NPCs, higher spawn rates)
env_overrides:
  ramp_merge:
    lane1_vehicles: [6, 8]      # cars in the lane the ego merges into (default [4, 6])
    lane0_vehicles: [3, 5]      # cars in the far main lane (default [2, 3])
  main_road_merge:
    lane0_vehicles: [4, 5]      # cars in the neighbouring main lane (default [2, 3])
  overtake:
    left_vehicles: [4, 6]       # cars in the overtaking lane (default [2, 4])
  hard_brake:
    left_vehicles: [3, 5]       # cars in the neighbouring lane (default [1, 3])
  cut_in:
    left_vehicles: [2, 3]       # cars behind the cutter in its lane (default [0, 2]; its
                                # 50 m stretch holds 3 at the 25 m spacing at most)
  intersection:
    initial_vehicle_count: 12   # traffic placed at the start (default 8)
    spawn_probability: 0.9      # new NPCs per second (default 0.6)
  roundabout:
    spawn_probability: 0.8      # new NPCs per second on the other entries (default 0.5)
    max_vehicles: 12            # NPC cap (default 8)
  traffic_light:
    vehicles_count: 10          # NPCs between the start and the stop line (default 6)
  speed_limit:
    vehicles_count: 10          # NPCs on the approach (default 6)
