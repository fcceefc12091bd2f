"""Geometry caches: the HDF5 cache (the dataset of record, resumable) and the USD caches written from it."""
