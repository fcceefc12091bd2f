"""Versions of the packages a cache depends on, recorded in every cache."""

from __future__ import annotations

from importlib import metadata

PACKAGES = ("clothgen", "warp-lang", "newton", "numpy", "scipy", "trimesh", "scikit-learn", "h5py", "usd-core",
            "pymeshlab")


def package_versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out
