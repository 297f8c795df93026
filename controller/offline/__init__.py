"""Offline work on recordings: replay, the calibration procedures and their files, plots.

Arrows: offline imports live (the loop's Decider, the recording format, the rig for the
calibration at the rig) and the shared modules; never the commands or the studies.
"""
