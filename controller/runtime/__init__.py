"""What runs on the robot every cycle: loop, gait state machine, smoothing, monitor, safety."""
