"""Sound verification of boxes: interval enclosures and branch and bound (docs/feasibility.md)."""
