"""File formats (no logic): meshes, EXR/PNG depth, atomic writes."""
