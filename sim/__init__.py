"""Simulation: the character (skeleton, proxies, skinning), the garment, and the Newton/Warp settle.

Consumes `poses`; knows nothing of `pipeline`.
"""


def quiet_warp() -> None:
    """Only Warp's warnings and errors (not its banner or a line per module load) reach the user's terminal."""
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
