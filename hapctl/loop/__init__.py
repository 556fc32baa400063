"""The closed loop: plan, execute, align, train, map entropy, plan again.

`run_exploration` drives any `Plant` (the lockstep simulator, the virtual rig, the physical rig)
through episodes; strategies decide each episode's path; the run store keeps everything.
"""
