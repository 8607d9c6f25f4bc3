# The gate's scenario: a short open road, so the study runs in a minute on a CI runner
# (3 traffic seeds x 2 shares). Replace it with yours; keep it short.
kind: highway
name: gate
seed: 1
duration_s: 90.0
penetration: 0.2
condition: automated
network:
  length_m: 1500.0
  lanes: 1
  ramp_at_m: 600.0
traffic:
  main_veh_per_hour: 1500.0
  ramp_veh_per_hour: 200.0
jam_trigger:
  enabled: false
metrics:
  warmup_s: 10.0
