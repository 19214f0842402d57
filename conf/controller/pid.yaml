# PID from ego-frame waypoints to highway-env ContinuousAction (drivelab.sim.control).
# TEX-Drive Sec. 4.1 quotes TransFuser's gains (longitudinal 5.0/0.5/1.0, lateral 0.75/0.75/0.3,
# buffer 40, throttle <= 0.75, brake 0.4, brake ratio 1.1); these are their adaptation to
# highway-env's units, each change documented and measured in drivelab/sim/control.py.
defaults:  # the typed schema (drivelab.config.schema): a wrong type fails before any work
  - /drivelab_schema/controller@_here_
  - _self_
long_kp: 0.25            # TransFuser 5.0 / 20: highway-env applies acceleration with no lag
long_ki: 0.025           # 0.5 / 20
long_kd: 0.05            # 1.0 / 20
lat_kp: 1.0              # on the pure-pursuit wheel angle (TransFuser 0.75 on the aim angle)
lat_ki: 0.0
lat_kd: 0.0
buffer: 20               # 2 s at 10 Hz (TransFuser: 40 steps at 20 Hz)
max_throttle: 0.75       # TransFuser's throttle cap, as a fraction of +5 m/s^2
max_brake: 1.0
brake_speed: 0.4         # m/s: desired speed below this -> brake (TransFuser's 0.4)
brake_ratio: 1.1         # brake when planned/current speed < 1 / 1.1
# aim point: the first waypoint >= 2.25 m (desired speed < 5.5 m/s) or 3.0 m away (TransFuser's).
# It only matters below ~6 m/s: waypoint 1 is 0.5 s ahead. 1.5 / 2.0 m were used for a while
# against the oracle straddling the lanes on overtake; the cause was the oracle's expert state
# (drivelab.eval.agent.WaypointOracle), and with it fixed both give 30/30 overtake seeds
# (100010-100039) and 6/6 on intersection, roundabout, traffic_light, hard_brake
# (docs/closed-loop.md).
aim_distance_slow: 2.25
aim_distance_fast: 3.0
aim_speed_threshold: 5.5
waypoint_dt: 0.5         # 2 Hz waypoints
control_dt: 0.1          # 10 Hz control
stand_speed: 0.01
