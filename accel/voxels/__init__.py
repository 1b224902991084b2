"""Voxel grids: six-separating voxelisation, Morton codes, and the exposed faces of a voxel set."""
