"""static package."""
