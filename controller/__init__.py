"""navctl's controller: the live run, the offline tools, the studies and the commands.

::

    controller/
        config.py, merit.py, output.py, progress.py, calibration_files.py   shared, light
        live/       the closed loop, its recording, the rig factory, the signal guard
        offline/    replay, the calibration procedures, the plots
        studies/    the compiled ensemble and the reproduction report
        commands/   the command line: the parser and one module per command

Arrows point one way: commands -> {studies, offline, live} -> shared; studies -> offline
(its figures); offline -> live (the Decider, the recording format). The shared modules import
no sub-package (tests/test_layout.py checks this, and that no import circle exists).
"""
