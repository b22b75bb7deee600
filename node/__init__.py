"""forksense's node runtime: the only package that imports Zenoh.

The session factory (`session`), the service base with its publishers, subscribers and ring feeders
(`runtime`), heap tuning (`heap`), the service command-line options (`options`) and CAN buses opened from
config, the CAN bus over Zenoh among them (`can`). Services import this and the `forksense` library, never
each other.
"""
