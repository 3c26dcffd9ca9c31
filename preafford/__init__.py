"""PreAfford: affordance-based pre-grasping with environmental features (SAPIEN 3, CPU-first)."""

import warnings

# SAPIEN probes for a Vulkan GPU on import; physics runs without one (notes/sapien.md).
warnings.filterwarnings("ignore", message="Failed to find system libvulkan")

__version__ = "0.1.0"
