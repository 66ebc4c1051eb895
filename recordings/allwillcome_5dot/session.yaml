# legcap session (legcap-session/1); see README.md for the keys.
format: legcap-session/1
rate_hz: 60.0
sensors:
  pelvis:
    file: pelvis.csv
    device_tag: Yao
    mounting: [1.0, 0.0, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  thigh_left:
    file: thigh_left.csv
    device_tag: zdt
    mounting: [0.0, 0.0, 1.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  thigh_right:
    file: thigh_right.csv
    device_tag: ydt
    mounting: [1.0, 0.0, 0.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  shank_left:
    file: shank_left.csv
    device_tag: zxt
    mounting: [0.0, 0.0, 1.0, 0.0]
    clock: {offset_us: 0.0, drift_ppm: 0.0}
  shank_right:
    file: shank_right.csv
    device_tag: yxt
    mounting: [1.0, 0.0, 0.0, 0.0]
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
  started: 2026-12-12_06:40:03_636 UTC
  ended: 2026-12-12_06:40:03_636 UTC
  source: legcap import
  files: {pelvis: ../shared/data/dot_csv/allwillcome/Pelvis_20210820_202113_836.csv,
    thigh_left: ../shared/data/dot_csv/allwillcome/LFemur_20210820_202113_831.csv,
    thigh_right: ../shared/data/dot_csv/allwillcome/RFemur_20210820_202113_840.csv,
    shank_left: ../shared/data/dot_csv/allwillcome/LTibia_20210820_202113_811.csv,
    shank_right: ../shared/data/dot_csv/allwillcome/RTibia_20210820_202113_825.csv}
  time_base: synced sensors (one shared sample clock)
calibrations: []
events: []
