"""The perception service: open-vocabulary objects in 3D, mover tracks and ego-motion."""
