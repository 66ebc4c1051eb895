"""The browser dashboard: a viser scene and panels fed by the pipeline, behind an access proxy."""
