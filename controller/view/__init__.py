"""The live view: a page in the browser for a run (see :mod:`controller.view.server`)."""
