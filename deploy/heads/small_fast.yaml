# A small, quick head with a stronger fovea: eyes 7 cm apart at 850 deg/s, a lens magnifying
# the fovea 9x up to 2 deg, 20 deg imaged at 115 px. Within the plausible range of issue 14
# (magnification 5-9, fovea edge 2-4 deg, 20 deg at 110-170 px, baseline 0.06-0.14 m,
# eye speeds 400-900 deg/s). Keys left out take deploy/heads/escher.yaml's values.
name: small_fast
lens:
  theta0_deg: 2.0
  magnification: 9.0
  r_theta1_px: 115.0
head:
  baseline: 0.07
  limits:
    pan: {lower_deg: -90.0, upper_deg: 90.0, max_speed_deg_s: 250.0, max_torque_nm: 20.0}
    tilt: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 250.0, max_torque_nm: 10.0}
    vergence_left: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 850.0, max_torque_nm: 1.0}
    vergence_right: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 850.0, max_torque_nm: 1.0}
