"""The experiment rollout_blocks (see its README.md)."""
