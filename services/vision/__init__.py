"""Vision: per eye and frame, the target's centroid and error, and its own image velocity.

- :mod:`.target` — the brightest blob and its sub-pixel centroid;
- :mod:`.egomotion` — sparse Lucas–Kanade flow on reused feature slots and a robust
  fit of the eye's rotation through the lens curve (the optics' datasheet);
- :mod:`.core` — :class:`~.core.VisionCore` (pure, one per eye) and
  :func:`~.core.reprocess` for recorded frames;
- :mod:`.service` — the Zenoh adapter (``escher run vision``);
- :mod:`.scenes` and :mod:`.bench` — frames with ground truth from the plant's
  renderer, for tests and the cost benchmark.
"""
