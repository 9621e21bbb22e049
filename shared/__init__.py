"""Contracts and plumbing that two or more UnderwaterVLA services agree on."""
