"""The world: reference trajectories, grid maps, the path planner."""
