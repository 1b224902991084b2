"""Scenes, voxelisation, acceleration-structure builders and the DDA ground truth."""
