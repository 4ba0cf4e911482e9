"""Generated genepi.v1 messages and stubs (written here when the package is built)."""
