"""Errors of the genepi package."""


class ConfigError(ValueError):
    """A config value that cannot drive a road; `field` is its dotted path (`road.length_m`)."""

    def __init__(self, message: str, field: str):
        super().__init__(message)
        self.field = field
