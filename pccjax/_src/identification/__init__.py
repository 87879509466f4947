"""Parameter fitting from measured motion."""
