# §5.3.5 disturbance rejection (Figs. 10-12): a periodic multi-frequency disturbance,
# synchronous with the spindle (orders 5, 30, 75 = 10, 60, 150 Hz at 120 rpm), much
# larger than the cutting force.
/**:
  ros__parameters:
    scenario: multi_freq
    seed: 1
    reference:
      kind: sine
      amplitude: 2.0e-5
      cycles_per_rev: 20
    multi_freq:
      enabled: true
      orders: [5.0, 30.0, 75.0]
      amplitudes: [0.3, 0.2, 0.1]
