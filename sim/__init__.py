"""Simulation: the character (skeleton, proxies, skinning), the garment, and the Newton/Warp settle.

Consumes `poses`; knows nothing of `pipeline`.
"""


NO_DRIVER = "Could not find or load the NVIDIA CUDA driver"


def quiet_warp() -> None:
    """Only Warp's warnings and errors reach the user's terminal: not its banner, a line per module load, or (on a
    machine without a GPU) the CUDA-driver notice its native code prints at start-up on every CPU command."""
    import os
    import tempfile

    import warp as wp

    from .newton_compat import warp_runtime_started

    wp.config.log_level = wp.LOG_WARNING
    if warp_runtime_started():
        return
    with tempfile.TemporaryFile(mode="w+b") as caught:
        saved = os.dup(2)
        try:
            os.dup2(caught.fileno(), 2)
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        text = caught.read().decode(errors="replace")
    rest = "".join(line for line in text.splitlines(keepends=True) if NO_DRIVER not in line)
    if rest:
        os.write(2, rest.encode())
