"""ik package."""
