# §5.3.4 robustness test (Table 2): the nominal experiment with a constant 1 N load on the tool.
/**:
  ros__parameters:
    scenario: load_1n
    seed: 1
    reference:
      kind: sine
      amplitude: 2.0e-5
      cycles_per_rev: 20
    spindle:
      rpm: 120.0
    load:
      force: 1.0
    plant:
      moving_mass: 0.1
