# The paper's set-up (Koerten, Abbink, Zgonnikov, section III): 21 cars on a single-lane
# ring of radius 42 m, speed limit about 7 m/s, cars bunched behind the ego at t = 0.
# Every key is optional; omitted keys take the defaults in hsc_cosim/config.py.
name: ring
seed: 1
duration_s: 480.0          # one 8-minute session
step_length_s: 0.1         # SUMO step
substep_s: 0.02            # co-simulation sub-step: pedals and car at 50 Hz
condition: automated
collision_action: stop     # stop the session at the ego's first contact, or continue

network:
  radius_m: 42.0
  lanes: 1
  speed_limit_mps: 7.0

traffic:
  n_vehicles: 20
  car_follow_model: IDM    # IDM or EIDM (IIDM + constant-acceleration heuristic)
  accel_mps2: 0.835        # calibrated on traffic seeds 1-50: see docs/calibration.md
  decel_mps2: 1.5
  tau_s: 1.0
  min_gap_m: 2.0
  length_m: 5.0
  speed_factor_dev: 0.02   # per-car desired-speed spread (drawn from seed and participant)
  accel_dev_mps2: 0.01     # per-car accel spread (drawn from seed and participant)
  placement: bunched
  bunched_spacing_m: 7.5

controller:
  u_mps: 7.0               # U of the FollowerStopper: the speed limit
  dx0_m: [4.5, 5.25, 6.0]
  d_mps2: [1.5, 1.0, 0.5]
  coast_band_mps: 0.25
  accel_pid: {kp: 1.0, ki: 0.01, kd: 0.05}
  brake_pid: {kp: 0.7, ki: -0.04, kd: 0.1}

vehicle:
  mass_kg: 1500.0
  engine_brake_force_n: 250.0  # two pedals only: an automatic gearbox (docs/fidelity.md)

metrics:
  transient_s: 75.0
  standstill_speed_mps: 0.1
