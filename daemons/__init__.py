"""Zenoh daemons: the processes of a swarm (environment, agent, rogue, spy, monitor) and what they share."""
