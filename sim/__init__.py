"""Simulation: the character (skeleton, proxies, skinning), the garment, and the Newton/Warp settle.

Consumes `poses`; knows nothing of `pipeline`.
"""
