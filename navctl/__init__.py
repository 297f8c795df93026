"""navctl: closed-loop navigation of a light-driven Janus microswimmer.

The repository's folders are this package's sub-packages: :mod:`navctl.strategies` (the
navigation laws), :mod:`navctl.imaging` (frame -> detection), :mod:`navctl.hardware` (device
protocols and drivers), :mod:`navctl.sim_camera` (the simulated rig) and
:mod:`navctl.controller` (the loop, recording, replay, studies, the command line).

The Python API (:mod:`navctl.api`) runs what the commands run, with their flags as keyword
arguments, and returns what they print with ``--json``::

    import navctl
    result = navctl.run("mindev", distance_um=20, seed=1)   # a simulated run, virtual time
    result.summary()["outcome"], len(result.steps)
    rows = navctl.simulate("onoff", alpha0_deg=[32, 63], runs=200)

``import navctl`` itself imports nothing heavy: the API loads on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from navctl.api import RunResult, Step, analyze, load_config, replay, run, simulate

__all__ = ["RunResult", "Step", "analyze", "load_config", "replay", "run", "simulate"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from navctl import api

        return getattr(api, name)
    raise AttributeError(f"module 'navctl' has no attribute {name!r}")
