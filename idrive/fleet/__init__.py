"""The swarm on one field: the robot side on the daemon's front, the coordinator, and the simulation."""
