"""What a run leaves: its trajectories, metrics, files on disk, the paper's figures, and
the trajectories read back from a recording of real processes."""
