"""ConRoom-v0: procedural multi-room houses in pybullet, rendered by a numba rasteriser."""
