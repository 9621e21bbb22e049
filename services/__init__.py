"""UnderwaterVLA services: one sub-package per process of the system diagram."""
