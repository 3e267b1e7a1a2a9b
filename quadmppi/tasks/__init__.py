"""What the drones are asked to fly: trajectories (line, figure-8, minimum snap, flatness), task families."""
