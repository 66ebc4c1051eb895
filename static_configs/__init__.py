"""The default configuration, shipped as the package data `legcap.static_configs`.

Found with `legcap.bundled.default_config_path()` from any working directory.
"""
