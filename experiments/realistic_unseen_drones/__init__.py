"""The experiment realistic_unseen_drones (see its README.md)."""
