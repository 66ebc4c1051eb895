# legcap default configuration. The same keys appear in a session's session.yaml;
# precedence: command-line option > the session's own values > this file.

# Where recordings started from the dashboard (sessions/<name>/), `--record NAME` and saved
# configurations (configs/<name>.yaml) go; created readable by you only. `--data-dir DIR` wins.
data_dir: ~/legcap

# Output rate of the sensors and the filter's tick rate, Hz (DOT: 1, 4, 10, 12, 15, 20, 30, 60).
rate_hz: 60

# Segment -> DOT sensor. device_tag is the tag set in the DOT app (or use `address: D4:22:CD:...`).
# mounting: constant quaternion [w, x, y, z] with q_segment = q_sensor ⊗ mounting;
# identity means the sensor's x-axis lies along the segment, pointing distally (the paper's assumption).
sensors:
  pelvis:      {device_tag: pelvis,      mounting: [1, 0, 0, 0]}
  thigh_left:  {device_tag: thigh_left,  mounting: [1, 0, 0, 0]}
  thigh_right: {device_tag: thigh_right, mounting: [1, 0, 0, 0]}
  shank_left:  {device_tag: shank_left,  mounting: [1, 0, 0, 0]}
  shank_right: {device_tag: shank_right, mounting: [1, 0, 0, 0]}

# Body model, metres. Lengths: hip to knee (L_p) and knee to ankle (L_d).
# hip_position_m: each hip joint centre in the pelvis sensor frame C (x anterior, y left, z up).
body:
  thigh_length_m: {left: 0.45, right: 0.45}
  shank_length_m: {left: 0.43, right: 0.43}
  hip_position_m:
    left:  [-0.05,  0.09, -0.10]
    right: [-0.05, -0.09, -0.10]

# Quaternion Kalman filter noise: per-tick variances of each quaternion component (dimensionless),
# a number (g·I, r·I) or four values [w, x, y, z] (a diagonal). Only G/R changes the estimate for
# isotropic noise: the steady gain is about sqrt(G/R) (here 0.05, a time constant of ~0.33 s at 60 Hz).
# max_gap_s: a sensor silent for longer than this (seconds) restarts from its next sample.
filter:
  G: 1.0e-6
  R: 4.0e-4
  max_gap_s: 0.5
