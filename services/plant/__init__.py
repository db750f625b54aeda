"""The plant's numerical core: ESCHeR's head, lens, image formation and stimuli.

Pure and Zenoh-free. A thin service adapter drives it:

- :mod:`.lens` — the foveated projection curve, its inverse and resolution curve;
- :mod:`.kinematics` — head geometry (:class:`HeadGeometry`) and exact forward kinematics;
- :mod:`.head` — the 4-DOF head in PyBullet with its 500 Hz servo and watchdog;
- :mod:`.render` — foveated image formation (panorama background + analytic targets);
- :mod:`.stimuli` — seeded scenario scripts (pin-point light, flashes, pendulum, gestures);
- :mod:`.truth` — ground truth per eye, for scoring only;
- :mod:`.oracle` — the model-based ("preprogrammed") gaze baseline.

Frames and conventions are documented in :mod:`.kinematics` (world, head, camera)
and :mod:`.lens` (camera frame to pixels).
"""
