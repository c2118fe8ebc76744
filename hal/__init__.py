"""The hardware abstraction layer: typed messages, async device interfaces, and the backend registry.

Nothing here imports a backend; ``hal.registry`` finds them by name. The package itself imports none of
its modules: each user names the one it needs (``hal.messages``, ``hal.errors``...), so that a small
client such as ``idrive ctl estop`` does not pay for the message types and config models it never uses.
"""
