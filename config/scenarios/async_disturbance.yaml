# Not in the paper: a disturbance that is NOT synchronous with the spindle (37.7 Hz,
# plus low-passed random force).  ILC cannot learn it; what remains is the feedback's job.
/**:
  ros__parameters:
    scenario: async_disturbance
    seed: 1
    reference:
      kind: sine
      amplitude: 2.0e-5
      cycles_per_rev: 20
    async:
      enabled: true
      freq_hz: 37.7
      amplitude: 0.1
      noise: 0.02
