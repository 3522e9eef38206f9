"""Analyses of what an agent's memory does: its norm along long streams (``con-bench analyze-memory``)
and what it holds, read by linear probes, beside how much memory the training labels ask for."""
