"""The bundled recordings, shipped as the package data `legcap.recordings` (see pyproject.toml).

Only the folders and files listed in pyproject.toml's package-data reach a wheel; find them with
`legcap.bundled.recording(name)`, never by a path relative to the working directory.
"""
