"""The black box: every bus message to MCAP — recorder, its writer thread, codecs, structlog tap, Foxglove schemas.

Reads ``idrive.control``'s record types; never imports ``idrive.daemon``, ``idrive.review``,
``idrive.bench`` or ``sim_backends``.
"""
