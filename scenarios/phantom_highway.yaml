# Phantom jams at highway speed without a bottleneck: a closed three-lane ring of
# 3 km (network.layout: ring), filled at the start with 35 cars per km and lane, evenly spaced
# (+-3 m) at the IDM's equilibrium speed. SUMO's IDM (a = 0.5, b = 1.5, T = 1.5 s, delta 4,
# s0 = 2 m) with LC2013 lane changing and speedFactor spread 0.1; no jam trigger, nobody enters
# or leaves. Stop-and-go waves form on their own within minutes and persist
# (docs/phantom_waves.md: 10 of 10 seeds). The on-ramp highway (scenarios/highway.yaml) is the
# bottleneck case.
kind: highway
name: phantom_highway
seed: 1
duration_s: 1500.0
step_length_s: 0.1
substep_s: 0.02
penetration: 0.0
condition: automated

network:
  layout: ring
  length_m: 3000.0
  lanes: 3
  lane_width_m: 3.5
  speed_limit_mps: 30.0

traffic:
  density_veh_per_km_lane: 35.0
  placement_jitter_m: 3.0
  accel_mps2: 0.5
  decel_mps2: 1.5
  tau_s: 1.5
  min_gap_m: 2.0
  length_m: 5.0
  speed_factor_dev: 0.1

jam_trigger:
  enabled: false

metrics:
  warmup_s: 900.0       # waves have formed by 600 s; the equipped cars have had 300 s
  slow_mps: 5.0         # smoothed traffic runs at 9-10 m/s: stop-and-go is below 5 m/s here

# With penetration > 0: SUMO drives the equipped cars too until 600 s (the waves form),
# then their chains take over. The PI with saturation (Stern et al. 2018) over a 180 s
# mean speed, under the safety layer: the window picked on traffic seeds 1-3
# (docs/phantom_controllers.md), validated on seeds 21-28 (README).
controller:
  kind: pi_saturation
  window_s: 180.0
  start_s: 600.0
  u_mps: 30.0
