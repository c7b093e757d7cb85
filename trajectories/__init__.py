"""Pour planning: tilt parameters to time-optimal Baxter joint trajectories."""
