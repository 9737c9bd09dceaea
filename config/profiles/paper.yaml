# The paper's own constants, kept as a named setting (python -m fts_control.experiment --profile paper).
# lambda1 = 500, lambda2 = 0.3 (§5.2); ILC with Q = identity (eq. 24) and no phase lead (eq. 26).
# Why this is not the default: see README "Paper setting vs tuned default" (errors of several um
# for SMC/ASMC on this plant; the ILC without Q diverges over many iterations).
/**:
  ros__parameters:
    smc:
      lambda1: 500.0
      lambda2: 0.3
    ilc:
      # The paper gives no K_P, K_D, lambda0.  These converge at first (like its Fig. 12) and
      # diverge slowly after ~100 iterations: see README "Paper setting vs tuned default".
      kp: 4.0e+5
      kd: 100.0
      ki: 0.0             # eq. (26) is PD-type: no integral learning term
      q_cutoff_hz: 0.0    # Q = identity (eq. 24)
      lead_samples: 0     # no phase lead
      law: pd             # eq. (26)'s PD-type law (the default is the model-based learning filter)
    asmc:
      eta_max: 15.0       # the bound this profile was measured with (the default is 5 since issue 13)
    pid:
      ki: 1.838e+8        # the gain this profile was measured with (the default is 2.3e8 since 2026-12-23)
