# legcap session (legcap-session/1); see README.md for the keys.
format: legcap-session/1
rate_hz: 100.0
sensors:
  pelvis:
    file: pelvis.csv
    device_tag: hip
    mounting: [0.7071067811865476, -0.7071067811865476, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  thigh_left:
    file: thigh_left.csv
    device_tag: upper_leg_left
    mounting: [0.5, -0.5, 0.5, -0.5]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  thigh_right:
    file: thigh_right.csv
    device_tag: upper_leg_right
    mounting: [0.5, -0.5, 0.5, -0.5]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  shank_left:
    file: shank_left.csv
    device_tag: lower_leg_left
    mounting: [0.5, -0.5, 0.5, -0.5]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  shank_right:
    file: shank_right.csv
    device_tag: lower_leg_right
    mounting: [0.5, -0.5, 0.5, -0.5]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
body:
  thigh_length_m: {left: 0.45, right: 0.45}
  shank_length_m: {left: 0.43, right: 0.43}
  hip_position_m:
    left: [-0.05, 0.09, -0.1]
    right: [-0.05, -0.09, -0.1]
filter: {G: 1.0e-06, R: 0.0004, max_gap_s: 0.5}
recording:
  state: complete
  started: 2026-12-12_06:40:02_733 UTC
  ended: 2026-12-12_06:40:02_733 UTC
  source: qmt full_body_example_data.mat (MIT, © 2021 Bo Yang)
  source_url: https://github.com/dlaidig/qmt/blob/0fa8d32eb461e14d78e9ddbd569664ea59bcea19/examples/full_body_example_data.mat
  licence: MIT
  note: the five lower-body segments of a real 16-IMU full-body recording; no reference
    truth; not pedalling. quat is the qmt segment orientation; gyr was rotated into
    that frame (gyr_session[k] = A·gyr_qmt[k + lag_samples]).
  segments_from: {pelvis: hip, thigh_left: upper_leg_left, thigh_right: upper_leg_right,
    shank_left: lower_leg_left, shank_right: lower_leg_right}
  samples_dropped_at_ends: 1
  gyro_rotation:
    pelvis:
      quaternion: [0.544637673, -0.54179525, -0.452778988, 0.452569221]
      angle_deg: 114.0002
      lag_samples: 1
      fit_samples: 988
      validation_samples: 4402
      axis_spread: 0.3591
      residual_deg_s: 1.9378
      rate_rms_deg_s: 60.9399
      integration_median_deg: 0.2355
      integration_p90_deg: 0.4114
      unrotated_integration_median_deg: 12.1872
      unrotated_integration_p90_deg: 21.393
      motion_median_deg: 7.893
      fits: true
    thigh_left:
      quaternion: [0.17163958, 0.729956467, 0.661454749, -0.013454587]
      angle_deg: 160.2337
      lag_samples: 1
      fit_samples: 1070
      validation_samples: 4592
      axis_spread: 0.3065
      residual_deg_s: 4.0149
      rate_rms_deg_s: 326.1605
      integration_median_deg: 0.7799
      integration_p90_deg: 1.1952
      unrotated_integration_median_deg: 71.9013
      unrotated_integration_p90_deg: 94.1396
      motion_median_deg: 38.3797
      fits: true
    thigh_right:
      quaternion: [0.703177862, 0.18097276, -0.048660163, 0.685873124]
      angle_deg: 90.635
      lag_samples: 1
      fit_samples: 1108
      validation_samples: 4591
      axis_spread: 0.3358
      residual_deg_s: 4.1051
      rate_rms_deg_s: 329.8862
      integration_median_deg: 0.7431
      integration_p90_deg: 1.2184
      unrotated_integration_median_deg: 28.1111
      unrotated_integration_p90_deg: 42.1355
      motion_median_deg: 41.2186
      fits: true
    shank_left:
      quaternion: [0.640757829, 0.299568556, 0.242863342, 0.663856522]
      angle_deg: 100.3033
      lag_samples: 1
      fit_samples: 1058
      validation_samples: 4596
      axis_spread: 0.3415
      residual_deg_s: 3.8458
      rate_rms_deg_s: 304.4097
      integration_median_deg: 0.7693
      integration_p90_deg: 1.2385
      unrotated_integration_median_deg: 37.6777
      unrotated_integration_p90_deg: 87.2775
      motion_median_deg: 48.3604
      fits: true
    shank_right:
      quaternion: [0.282716196, 0.681114009, 0.623760672, 0.258993984]
      angle_deg: 147.1552
      lag_samples: 1
      fit_samples: 1008
      validation_samples: 4546
      axis_spread: 0.4007
      residual_deg_s: 3.8062
      rate_rms_deg_s: 292.3273
      integration_median_deg: 0.8568
      integration_p90_deg: 1.3632
      unrotated_integration_median_deg: 83.8221
      unrotated_integration_p90_deg: 105.2064
      motion_median_deg: 47.7736
      fits: true
calibrations: []
events: []
