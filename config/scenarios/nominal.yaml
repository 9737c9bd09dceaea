# The paper's sinusoidal tracking experiment (§5.3.1-5.3.3, Table 1):
# 20 um peak, 40 Hz (20 undulations per revolution at 120 rpm), 10 iterations of 0.5 s,
# with hysteresis, cutting force, model uncertainty and the unmodelled 4 kHz mode.
/**:
  ros__parameters:
    scenario: nominal
    seed: 1
    reference:
      kind: sine
      amplitude: 2.0e-5
      cycles_per_rev: 20
    spindle:
      rpm: 120.0
    plant:
      mismatch_a1: 0.08
      mismatch_a2: 0.30
      mismatch_b: 0.10
      moving_mass: 0.1
      delay_samples: 1
    hysteresis:
      enabled: true
    cutting:
      enabled: true
    hf_mode:
      enabled: true
      freq_hz: 4000.0
      zeta: 0.05
