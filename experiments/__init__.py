"""Experiments: what runs whole swarms and sweeps (the launcher, the paper's sweep, the inference stage).

The layer above records and daemons: it may import both, and only the CLI imports it.
"""
