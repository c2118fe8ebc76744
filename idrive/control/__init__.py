"""The robot's core: state tables, FSM, failsafe, supervisor, strokes, missions, navigation, pose, power.

Runs the robot and nothing else: it never imports ``idrive.daemon``, ``idrive.recording``,
``idrive.review``, ``idrive.bench`` or ``sim_backends`` — no socket, no file format, no simulator.
"""
