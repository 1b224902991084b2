"""The trace-driven SIMT warp simulator: reconvergence stacks, the cache model, datasets."""
