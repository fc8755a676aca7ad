"""LPR methods: the interface (base.py), one method per file, and the registry that lists and creates them."""

from lprbench.methods.registry import METHODS, create_method, get_method, list_methods

__all__ = ["METHODS", "create_method", "get_method", "list_methods"]
