# The long-term stability experiment (paper §3.6, §4; issue 15): three phases, run one
# after the other with the same controllers (each phase resumes the weights, and the
# memory's map, the phase before left), once with the memory and once without it.
#
#   a  the repertoire: gestures of the four kinds, tracked while the memory learns them
#   b  a discontinuity: another stimulus regime, long enough for the continuously
#      adapting controllers to drift
#   c  the repertoire again (the same kinds and ranges, a new draw)
#
# Scored: tracking error over (c) against the end of (a) (its last third), with the
# memory and without it, and the error gesture by gesture through (c).
# Durations are simulated seconds; `quick_s` is the quick run's.
phases:
  - name: a
    duration_s: 240
    quick_s: 120
    seed_offset: 0
    stimulus:
      kind: gestures
      cycles: [1, 1]
      duration_s: [1.5, 2.5]
      amplitude_m: [0.1, 0.25]
      blank_s: [0.4, 0.7]
  - name: b
    duration_s: 240
    quick_s: 120
    seed_offset: 3000
    stimulus:
      kind: peripheral_flashes
      gap_s: [0.6, 1.2]
      duration_s: 0.8
      min_offset_deg: 10
      max_offset_deg: 30
  - name: c
    duration_s: 90
    quick_s: 60
    seed_offset: 2000
    stimulus:
      kind: gestures
      cycles: [1, 1]
      duration_s: [1.5, 2.5]
      amplitude_m: [0.1, 0.25]
      blank_s: [0.4, 0.7]
