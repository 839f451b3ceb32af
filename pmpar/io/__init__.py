"""Output: the H5MD particle file written collectively by all ranks."""
