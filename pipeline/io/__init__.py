"""Readers and writers: every byte from or to disk goes through this package."""
