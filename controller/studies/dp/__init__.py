"""Dynamic programming: the Bellman-optimal policies of the model (``navctl optimize --method
dp``), their lattice chains and solvers, and the tables they give."""

from __future__ import annotations


def navctl_version() -> str:
    """The installed navctl's version, for a dp table's provenance ("unknown" if not
    installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("navctl")
    except PackageNotFoundError:
        return "unknown"
