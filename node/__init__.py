"""forksense's node runtime: the only package that imports Zenoh.

The session factory (`session`), the service base (`service`), its publishers, subscribers and ring
feeders (`pubsub`), its Health meters (`health`), all gathered in `runtime` for the services; heap tuning
(`heap`), the service command-line options (`options`) and CAN buses opened from
config, the CAN bus over Zenoh among them (`can`). Services import this and the `forksense` library, never
each other.
"""
