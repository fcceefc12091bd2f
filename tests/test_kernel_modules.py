"""The project's Warp kernels compile forward code only: nothing differentiates a settle, and the adjoints are most
of a module's compile time on a machine's first run (sim.equilibrium for sm_90: 20.9 s with them, 2.6 s without)."""

from __future__ import annotations

import importlib
import os
import pkgutil

import warp as wp
from warp._src.context import Kernel

import sim
from sim.fused_sweep import make_fused_kernel
from sim.shared_topology import make_plain_kernel, make_tiled_kernel, make_world_minor_kernel


def _backward(kernel: Kernel) -> bool:
    """Whether Warp generates the kernel's adjoint: its own option, else its module's, else the global one."""
    own = kernel.options.get("enable_backward")
    if own is not None:
        return bool(own)
    mod = kernel.module.options.get("enable_backward")
    return bool(wp.config.enable_backward if mod is None else mod)


def test_no_kernel_of_sim_compiles_an_adjoint():
    """Every module-level kernel of every sim module, and the kernels the factories make. Fails when a module of
    kernels lacks `wp.set_module_options({"enable_backward": False})` (or its kernels the decorator's flag)."""
    kernels = []
    for info in pkgutil.iter_modules([os.path.dirname(sim.__file__)]):
        mod = importlib.import_module(f"sim.{info.name}")
        kernels += [(f"sim.{info.name}.{name}", k) for name, k in vars(mod).items() if isinstance(k, Kernel)]
    kernels += [(f.__name__, f(64)) for f in (make_plain_kernel, make_tiled_kernel, make_world_minor_kernel)]
    kernels += [("make_fused_kernel", make_fused_kernel(64, 2, lean)) for lean in (False, True)]
    assert len(kernels) > 20  # the modules were found
    assert [name for name, k in kernels if _backward(k)] == []
