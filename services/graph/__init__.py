"""The graph service: the Embodied Graph: construction, filtering, hierarchy, memory."""
