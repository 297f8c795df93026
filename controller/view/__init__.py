"""The live view: a page in the browser for a run (see :mod:`navctl.controller.view.server`)."""
