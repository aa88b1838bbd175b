"""planning: scenarios, generalized obstacles, physical targets, evaluation and tuning.

Not built yet: see the planning and tuning issues.
"""
