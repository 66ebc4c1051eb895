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
filter: {G: 1.0e-06, R: 0.0004, max_gap_s: 0.5, smoother: true}
reference: reference.csv
recording:
  state: complete
  started: 2026-12-17_13:05:16_224 UTC
  ended: 2026-12-17_13:05:16_224 UTC
  source: legcap simulate
  simulation:
    seconds: 40.0
    seed: 14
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
    standing_s: 6.0
    mounting_error_deg: 20.0
    heading_offset_deg: 0.0
    motion: pedalling
    cycle_s: 0.0
    turn_deg: 0.0
    device_smoothing_s: 0.0
    output: paper-like
  true_mounting:
  - [0.984807753012208, -0.04728978462998839, 0.1670262301863393, 0.004427675059792583]
  - [0.984807753012208, 0.06152161178360134, 0.12298915438826749, -0.10603041447364314]
  - [0.984807753012208, 0.16341605928143835, -0.0540291858674397, 0.023015826087127347]
  - [0.984807753012208, 0.17334683463547496, -0.007229315472274776, 0.00723197944614279]
  - [0.984807753012208, -0.040168509403678665, 0.026251156830625014, -0.16688636021073233]
calibrations: []
events: []
