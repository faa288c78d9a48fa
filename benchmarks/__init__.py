from importlib import metadata as _metadata

try:   # pyproject.toml's version, as installed
    __version__ = _metadata.version("scope-hexapod")
except _metadata.PackageNotFoundError:   # sources on sys.path without an install
    __version__ = "unknown"

