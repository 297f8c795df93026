"""navctl: closed-loop navigation of a light-driven Janus microswimmer.

The repository's folders are this package's sub-packages: :mod:`navctl.strategies` (the
navigation laws), :mod:`navctl.imaging` (frame -> detection), :mod:`navctl.hardware` (device
protocols and drivers), :mod:`navctl.sim_camera` (the simulated rig) and
:mod:`navctl.controller` (the loop, recording, replay, studies, the command line).
"""
