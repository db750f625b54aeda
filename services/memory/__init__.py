"""The sensorimotor memory (paper §4): gestures segmented by their blank periods, turned
into fixed-length sensorimotor patterns, ordered by a Kohonen map trained at run time,
recognised, and answered with the class's prototypical motion (see docs/ARCHITECTURE.md,
"Sensorimotor memory")."""
