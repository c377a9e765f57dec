"""Benchmarks (``make bench``); speed claims come only from here."""
