"""Pose space: the SMPL skeleton topology, joint limits, random sampling and pose-set files.

Upstream of everything: it imports nothing from `sim` or `pipeline`.
"""
