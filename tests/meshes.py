"""Tiny meshes shared by the tests."""

import numpy as np


def grid_mesh(n: int = 6, x: tuple[float, float] = (0.0, 40.0), y: tuple[float, float] = (100.0, 140.0),
              z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """An n x n vertex grid in the plane z (cm), two triangles per cell: (V, 3) vertices, (F, 3) faces."""
    gx, gy = np.meshgrid(np.linspace(*x, n), np.linspace(*y, n))
    v = np.stack([gx.ravel(), gy.ravel(), np.full(n * n, z)], 1)
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            f += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
    return v, np.array(f)
