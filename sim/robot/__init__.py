"""The robot: kinematics, velocity dynamics, the inner-loop plants, the MuJoCo model."""
