"""The simulated robot at work: simulate, the demo, soak, fault injection, benchmarks.

The one wing of ``idrive`` that imports ``sim_backends``; nothing else in ``idrive`` imports it
(``idrive.cli`` only dispatches here).
"""
