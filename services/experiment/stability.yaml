# The long-term stability experiment (paper §3.6, §4; issue 15): phases run one after the
# other with the same controllers (each phase resumes the weights, and the memory's map,
# the phase before left), once with the memory and once without it.
#
#   a      the repertoire: gestures of the four kinds, tracked while the memory learns them
#   a_end  the end of (a): a probe draw of the repertoire (the memory still learning)
#   b      a discontinuity: another stimulus regime, long enough for the continuously
#          adapting controllers to drift
#   c      the repertoire again: the same probe draw as a_end, gesture for gesture
#
# Scored: tracking error over (c) against a_end, with the memory and without it, and the
# error gesture by gesture through (c). Durations are simulated seconds; `quick_s` is the
# quick run's; `memory` is the memory's mode in that phase (the memory arm only).
#
# (b) was first peripheral flashes (0.8 s each, every 0.6-1.2 s, 10-30 deg away) and then
# random target jumps with 4 s of fixation after each: without the memory, neither degraded
# (c) (error in (c) / end of (a): 0.70 and 0.83, seed 0, quick; the jumps keep training
# the controllers). A still target that the head fixates does: each controller keeps
# learning from an error near zero, and its weight decay (1e-4 of every weight per
# update) erodes what the gestures taught it (1.27 over (c), 1.65 over its first third).
#
# With the memory, (b) is a stretch with no blank: the memory cuts it into episodes of 4 s,
# learns the first (novel: the controllers adapt) and, once they are a class of their own,
# answers each next one with its hold, under which the controllers do not learn; in (c) it
# answers each recognised gesture after its end, and the reproduction gives way to tracking
# when the next gesture appears (docs/stability/README.md).
phases:
  - name: a
    duration_s: 240
    quick_s: 120
    seed_offset: 0
    memory: learn
    stimulus: &repertoire
      kind: gestures
      cycles: [1, 1]
      duration_s: [1.5, 2.5]
      amplitude_m: [0.1, 0.25]
      blank_s: [0.4, 0.7]
  - name: a_end
    duration_s: 90
    quick_s: 60
    seed_offset: 2000
    memory: learn
    stimulus: *repertoire
  - name: b
    duration_s: 240
    quick_s: 120
    seed_offset: 3000
    memory: full
    stimulus:
      kind: fixed_light
  - name: c
    duration_s: 90
    quick_s: 60
    seed_offset: 2000
    memory: full
    stimulus: *repertoire
