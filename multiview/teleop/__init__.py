"""Live two-camera teleop: capture -> estimate -> sync -> fuse -> filter -> fixed-rate ZMQ stream.

See docs/stream_schema.md for the message format and ``mvfuse teleop --help``.
"""
