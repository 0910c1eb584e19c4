"""The control law and the dynamics model (numpy + pinocchio); no I/O, no clocks, no MuJoCo."""
