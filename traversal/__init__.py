"""OpenCL traversal kernels for the BVH, KD tree and octree, and the host code that builds, runs and times them."""
