"""The first stage: scenes, voxels, acceleration structures, their files, and the ground truth.

Subpackages, in the order data flows through them: :mod:`accel.scenes` (meshes, scene
descriptions, built-in scenes), :mod:`accel.voxels` (voxelisation, Morton codes),
:mod:`accel.builders` (node layouts, the BVH, KD and octree builders, statistics),
:mod:`accel.files` (voxel and tree files) and :mod:`accel.oracle` (the DDA the kernels
are checked against).  :mod:`accel.util` holds the helpers every layer imports.
"""
