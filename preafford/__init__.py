"""PreAfford: affordance-based pre-grasping with environmental features (SAPIEN 3, CPU-first)."""

__version__ = "0.1.0"
