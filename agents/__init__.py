"""Controllers that act on the SEARL meta-environment (mutation policies)."""

from agents.base import MutationPolicy
from agents.uniform import UniformMutationPolicy

__all__ = ["MutationPolicy", "UniformMutationPolicy"]
