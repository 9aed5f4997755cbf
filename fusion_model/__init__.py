"""Body model, rotations, the fusion network, its training, data synthesis and metrics.

Knows nothing of capture files, sockets or viewers.
"""
