"""Experts: who gives the action for an env's current state (see ``base.Expert``)."""

from ask4help.experts.base import Expert
from ask4help.experts.shortest_path import ShortestPathExpert

__all__ = ["Expert", "ShortestPathExpert"]
