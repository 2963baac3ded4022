"""Self-supervised depth and pose learning (SC-Depth): networks, geometry, losses, export, runtime."""
