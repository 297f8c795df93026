"""The live run: the rig (``rig.py``, the one owner of the devices), the closed loop
(``loop.py``) and the schedule and frame feed it ticks on (``ticks.py``), the typed steps
(``steps.py``) and the hub that hands them to isolated subscribers (``events.py``), the
recording (``recording.py``), one run whole (``session.py``), the propulsion calibration at the
rig (``calibration.py``) and what the live view may ask of a run (``control.py``).

Arrows: live imports only the shared modules of :mod:`navctl.controller` and the hardware,
imaging, strategies and sim_camera packages.
"""
