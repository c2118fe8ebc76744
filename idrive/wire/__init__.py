"""The protocols two processes of the project speak: JSON-RPC 2.0 (the daemon's socket, page and the
fleet coordinator's own socket) and the fleet's MQTT messages (the robot and the coordinator). Shared
ground, so that neither side imports the other."""
