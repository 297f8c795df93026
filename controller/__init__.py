"""navctl's controller: the live run, the offline tools, the studies and the commands.

::

    controller/
        config.py, merit.py, output.py, progress.py, logs.py, signals.py, inputs.py,
        calibration_files.py, policy_files.py      shared, light: imported by every room
        live/       the live run: the rig (one owner of the devices), the loop and its ticks,
                    the typed steps and their subscribers, the recording, the session, the
                    propulsion calibration at the rig, the live view's control
        offline/    replay, the recorded view's run, the calibration fits, the plots
        studies/    the compiled ensemble, the optimiser, the reports, Dask
        view/       the live view's server and page (a subscriber of the run)
        commands/   the command line: the parser, the flag table, one module per command

Arrows point one way: commands -> {studies, offline, view, live} -> shared; studies ->
offline (its figures); offline -> live (the Decider, the recording format); view -> live (the
steps, the control). The shared modules import no sub-package (tests/test_layout.py checks
this, and that no import circle exists). The Python API (:mod:`navctl.api`) sits above it all.
"""
