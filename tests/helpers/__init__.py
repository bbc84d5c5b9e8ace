"""Helpers shared by the tests: synthetic logs, datasets, drives, training sets, and where ../shared is."""
