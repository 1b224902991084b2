"""Scenes: triangle meshes, scene descriptions (camera, lights, resolutions) and the built-in procedural scenes.

The shipped descriptions (``*.toml``) live in this folder too."""
