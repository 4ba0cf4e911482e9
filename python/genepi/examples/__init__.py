"""Runnable examples: ``python -m genepi.examples.act ADDRESS``."""
