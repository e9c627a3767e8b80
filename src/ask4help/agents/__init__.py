"""Frozen agents: the interface (``base.py``), the built-in agents of the tasks, their training (PPO,
DAgger) and loading."""
