# ESCHeR's head, as the code's defaults give it (a test checks they are equal).
# A head description: the plant builds its head from it (`escher run plant --head-file FILE`),
# vision takes its datasheet lens from one (`escher run vision --head-file FILE`), the oracle its
# exact model. Every key is optional (left out: this file's value); unknown keys are refused.
# Copy this file to model your own head. Angles in degrees unless said, lengths in metres.
name: escher

# The foveated lens (services/optics/lens.py): perspective fovea up to theta0, log-of-spherical
# to theta1, spherical beyond; f0 = magnification * k, k from r(theta1) = r_theta1_px.
lens:
  theta0_deg: 2.5          # edge of the perspective fovea
  theta1_deg: 20.0         # start of the spherical periphery
  theta_max_deg: 60.0      # half field of view
  magnification: 7.7       # f0 / k, fovea against periphery
  r_theta1_px: 140.0       # image radius at theta1, px
  width: 480               # image size, px
  height: 480

# The head (services/optics/kinematics.py): pan, tilt, two vergences.
head:
  baseline: 0.1            # between the vergence axes (human: 0.063)
  tilt_height: 0.1         # tilt axis above the pan base
  eye_height: 0.03         # vergence joints above the tilt axis
  eye_forward: 0.0         # vergence joints in front of the tilt axis
  limits:                  # if given: all four joints, every field
    pan: {lower_deg: -90.0, upper_deg: 90.0, max_speed_deg_s: 200.0, max_torque_nm: 20.0}
    tilt: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 200.0, max_torque_nm: 10.0}
    vergence_left: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 600.0, max_torque_nm: 1.0}
    vergence_right: {lower_deg: -45.0, upper_deg: 45.0, max_speed_deg_s: 600.0, max_torque_nm: 1.0}
  servo_hz: 500.0          # servo loop rate (ESCHeR's transputers)
  frame_rate_hz: 30.0      # camera frame rate (the plant's --fps, unless given); moves end on frames
  watchdog_s: 0.2          # a joint without commands for this long is held
  gravity: 9.81            # m/s^2 (the pendulum needs it)
  initial_q: {pan: 0.0, tilt: 0.0, vergence_left: 0.0, vergence_right: 0.0}   # rad
