"""Retrieval: natural-language goals over the Embodied Graph, and the HTTP API."""
