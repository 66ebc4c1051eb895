# legcap session (legcap-session/1); see README.md for the keys.
format: legcap-session/1
rate_hz: 60.0
sensors:
  pelvis:
    file: pelvis.csv
    device_tag: pelvis
    mounting: [1.0, 0.0, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  thigh_left:
    file: thigh_left.csv
    device_tag: thigh_left
    mounting: [1.0, 0.0, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  thigh_right:
    file: thigh_right.csv
    device_tag: thigh_right
    mounting: [1.0, 0.0, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  shank_left:
    file: shank_left.csv
    device_tag: shank_left
    mounting: [1.0, 0.0, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  shank_right:
    file: shank_right.csv
    device_tag: shank_right
    mounting: [1.0, 0.0, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
body:
  thigh_length_m: {left: 0.45, right: 0.45}
  shank_length_m: {left: 0.43, right: 0.43}
  hip_position_m:
    left: [-0.05, 0.09, -0.1]
    right: [-0.05, -0.09, -0.1]
filter: {G: 1.0e-06, R: 0.0004, max_gap_s: 0.5}
reference: reference.csv
recording:
  state: complete
  started: 2026-12-12_06:05:45_139 UTC
  ended: 2026-12-12_06:05:45_139 UTC
  source: legcap simulate
  simulation:
    seconds: 60.0
    seed: 1
    loss: 0.02
    rate_hz: 60.0
    cadence_rpm: 60.0
    hip_flexion_deg: [20.0, 60.0]
    knee_flexion_deg: [30.0, 110.0]
    orientation_noise_deg: 1.5
    correlated_noise_deg: 1.0
    correlated_noise_tau_s: 0.3
    heading_drift_deg_per_sqrt_min: 0.5
    gyro_noise_rad_s: 0.01
    gyro_bias_rad_s: 0.01
calibrations: []
events: []
