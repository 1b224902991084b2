"""voxtrace's files: Parquet with ``voxtrace.*`` metadata for voxels and trees."""
