"""opt: ergodic trajectory optimisation (pure numerics: numpy and casadi; imports nothing of ours)."""
