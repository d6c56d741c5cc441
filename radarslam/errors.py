"""Project exceptions. The CLI prints any of these as one line and exits with code 2."""


class RadarSlamError(Exception):
    """Bad input or a request the project cannot honour."""


class DatasetError(RadarSlamError):
    """A path that is not a readable dataset, or a dataset whose content is invalid."""


class ConfigError(RadarSlamError):
    """An option value, scenario or fault spec that cannot be used."""
