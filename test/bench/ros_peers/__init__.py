"""Standalone processes of the node benchmark (publisher, bare subscriber), run as scripts."""
