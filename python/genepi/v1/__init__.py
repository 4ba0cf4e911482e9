"""genepi.v1 messages and stubs, generated from the repository's proto/ (python/scripts/gen_stubs.py)."""
