"""Acceleration structures over voxels: node layouts, the BVH, KD and octree builders, tree statistics."""
