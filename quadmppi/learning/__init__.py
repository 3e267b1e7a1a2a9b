"""Learning the dynamics: training, checkpoints, open-loop prediction error."""
