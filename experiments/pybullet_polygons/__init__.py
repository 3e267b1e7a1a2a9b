"""The experiment pybullet_polygons (see its README.md)."""
