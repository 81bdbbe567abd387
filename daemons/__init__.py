"""Zenoh daemons: the environment and agent processes of a swarm (issue: the swarm)."""
