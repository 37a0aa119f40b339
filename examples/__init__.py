"""Example tasks (package data: the demo's embedded default) and runnable examples of the Python API."""
