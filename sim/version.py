"""The installed package version, for provenance records."""

from __future__ import annotations

from importlib import metadata

__all__ = ["package_version"]


def package_version() -> str:
    """``motor-resonance``'s version, or ``"unknown"`` when run from an uninstalled tree."""
    try:
        return metadata.version("motor-resonance")
    except metadata.PackageNotFoundError:
        return "unknown"
