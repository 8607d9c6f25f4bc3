# An open road for penetration-rate studies: a straight three-lane highway of
# 5 km with an on-ramp at 2 km, SUMO traffic (IDM, LC2013 lane changing) and a share of
# equipped cars whose longitudinal control is the chain (hsc_cosim/chain.py, a slot per car).
# A temporary slow-down of one car at 4 km triggers stop-and-go waves.
kind: highway
name: highway
seed: 1
duration_s: 900.0
step_length_s: 0.1
substep_s: 0.02
penetration: 0.05
condition: automated

network:
  length_m: 5000.0
  lanes: 3
  speed_limit_mps: 33.33
  ramp_at_m: 2000.0
  accel_lane_m: 250.0

traffic:
  main_veh_per_hour: 6000.0
  ramp_veh_per_hour: 600.0
  accel_mps2: 1.0
  decel_mps2: 2.0
  tau_s: 1.2
  min_gap_m: 2.0
  speed_factor_dev: 0.1

jam_trigger:
  time_s: 300.0
  position_m: 4000.0
  speed_mps: 5.0
  duration_s: 20.0

controller:
  u_mps: 33.33          # U is each car's lane limit where it drives; this is the default
