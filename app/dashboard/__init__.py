"""The browser dashboard (viser behind an authenticating proxy).

The public surface is small: `serve_dashboard` starts it and returns a `ServedDashboard` (its
links, `close`, and the `Dashboard` that takes a pipeline with `attach(pipeline, context)`);
`DashboardContext` says what is being shown (a replay, live sensors, a reference). Everything else
in this package is private to it.
"""

from legcap.dashboard.context import DashboardContext
from legcap.dashboard.server import ServedDashboard, serve_dashboard

__all__ = ["DashboardContext", "ServedDashboard", "serve_dashboard"]
