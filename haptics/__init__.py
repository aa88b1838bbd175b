"""haptics: the force-feedback gestural device as a differentiable plant.

Not built yet: see the haptics issue.
"""
