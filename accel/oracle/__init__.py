"""The ground truth the kernels are checked against: a sparse 3D-DDA."""
