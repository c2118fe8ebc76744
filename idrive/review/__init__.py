"""After the run: ``idrive log`` info/check/recover/export, plots, replay, calibration, capture decoding.

Reads recordings (``idrive.recording``) and re-runs ``idrive.control``; never imports ``idrive.daemon``,
``idrive.bench`` or ``sim_backends``.
"""
