"""The standard library's TOML reader, or tomli on Python 3.10 (same API): the one place the
analysis package chooses between them."""
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = ["tomllib"]
