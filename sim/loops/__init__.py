"""The loops: kinematic and closed loop, their results and metrics."""
