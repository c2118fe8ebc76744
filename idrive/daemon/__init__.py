"""The surface on the tablet: ``idrive run``, the JSON-RPC protocol, server and methods, ``idrive ctl``, sd_notify.

Talks to the robot only through ``idrive.control``; never imports ``idrive.review``, ``idrive.bench``
or ``sim_backends`` (the daemon on the tablet must not depend on review tools or the simulator).
"""
