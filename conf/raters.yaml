# python -m drivelab.raters [scale=...] [data.root=DIR] [workers=N] [force=true]: rater-like
#   reference trajectories for the open-loop trust-region score (docs/openloop-score.md),
#   written to <data.root>/raters/references.npz + raters.json (reused while they match).
defaults:
  - train
  - /drivelab_schema/raters@raters  # its typed schema (drivelab.config.schema)
  - _self_

task_name: raters
force: false          # rebuild even when the references on disk match
raters:
  every: 5            # annotate every this many 10 Hz steps (clean, full-horizon steps only)
  speeds: null        # candidate target speeds (m/s); null: the scenario's search_speeds, else
                      #   0, 0.4, 0.7, 1.0 x its cruise speed (SearchExpert.candidates)
  lane_shifts: [-1, 0, 1]  # x each speed: stay, one lane left (-1), one lane right (+1)
  # quality: the logged trajectory gets `logged`; a kept candidate
  #   min + (max - min) * clip(progress / best progress, 0, 1)
  #   - red_light * (red lights run) - speeding * (any speeding step), clipped to [min, max]
  quality:
    logged: 10.0
    min: 5.0          # above the score's floor (openloop.trust_region.floor: 4)
    max: 9.0          # below the logged trajectory's 10
    red_light: 2.0
    speeding: 2.0
  safety_steps: 30    # a candidate must not crash or leave the road within this many steps (3 s)
  duplicate_m: 0.5    # a candidate within this of a better reference at every waypoint is dropped
  pose_tolerance_m: 1.0e-3  # re-simulated vs stored ego position, at every step
