"""Ensemble studies: the compiled ensemble, its kernel, and the paper's reproduction report.

Arrows: studies import the shared modules and offline.plots (the report's figures).
"""
