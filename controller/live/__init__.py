"""The live run: the closed loop, its recording, the rig it drives, and the signal guard.

Arrows: live imports only the shared modules of :mod:`controller` (config, merit, output,
calibration_files) and the hardware, imaging, strategies and sim_camera packages.
"""
