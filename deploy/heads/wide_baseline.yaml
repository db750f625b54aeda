# A bigger, slower head than ESCHeR's: eyes 13 cm apart, turning at 450 deg/s; ESCHeR's lens.
# Within the plausible range the learning must cope with (issue 14: baseline 0.06-0.14 m,
# eye speeds 400-900 deg/s). Keys left out take deploy/heads/escher.yaml's values.
name: wide_baseline
head:
  baseline: 0.13
  limits:
    pan: {lower_deg: -90.0, upper_deg: 90.0, max_speed_deg_s: 200.0, max_torque_nm: 20.0}
    tilt: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 200.0, max_torque_nm: 10.0}
    vergence_left: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 450.0, max_torque_nm: 1.0}
    vergence_right: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 450.0, max_torque_nm: 1.0}
