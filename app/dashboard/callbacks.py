"""How a browser's controls act: one browser's panel, and the wrappers every callback goes through.

A callback runs only for an event that the panel's own browser sent with the operator's role
(`acting`); a button's outcome goes back to that browser as a notification (`notify`). The panel
modules (legcap.dashboard.panels, guided_panel, sessions_panel) build on this one.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import viser

from legcap.dashboard.access import OPERATOR
from legcap.errors import UserError

log = logging.getLogger("legcap.dashboard")

#: A browser's GUI event (viser's, for any kind of control).
Event = viser.GuiEvent[Any]


@dataclass
class ClientPanel:
    """One browser's controls (viser GUI elements are per client so that a viewer's are
    disabled and each browser picks its own sensor, joint and window)."""

    client: viser.ClientHandle
    role: str
    handles: dict[str, Any] = field(default_factory=dict)
    sensor: str = "thigh_left"
    joint: str = "knee_left"
    window_s: float = 10.0
    failures_told: int = 0  # failed recordings this browser has been notified of


def acting(p: ClientPanel, handler: Callable[[Event], object]) -> Callable[[Event], None]:
    """Every control's callback goes through here: it runs only for an event that this panel's
    own browser sent with the operator's role. A viewer's update that reached viser anyway (its
    messages are dropped at viser's port, legcap.dashboard.upstream_gate) changes nothing."""

    def guarded(event: Event) -> None:
        client = event.client
        if client is None or client.client_id != p.client.client_id or p.role != OPERATOR:
            return  # Python's own assignments echo back with no client; a viewer may not act
        handler(event)

    return guarded


def notify(e: Event, title: str, action: Callable[[], object]) -> None:
    """Run a button's action; the browser that pressed it gets the outcome as a notification
    (plain text: viser's notifications render no markdown). A refusal stays until it is closed
    (on a busy PC the click may land long after it was made) and goes to the log."""
    if e.client is None:
        return
    try:
        e.client.add_notification(title, str(action()), auto_close_seconds=4.0)
    except UserError as exc:
        log.warning("dashboard: %s refused: %s", title, exc)
        e.client.add_notification(title, str(exc), color="red")


def notifying(p: ClientPanel, title: str, action: Callable[[], object]) -> Callable[[Event], None]:
    """A button's callback that runs `action` and notifies (`notify`)."""
    return acting(p, lambda e: notify(e, title, action))


def from_browser(p: ClientPanel, apply: Callable[[object], object]) -> Callable[[Event], None]:
    """A control's callback that applies the value the operator's browser sent."""
    return acting(p, lambda event: apply(getattr(event.target, "value", None)))


def flag_from_browser(p: ClientPanel, apply: Callable[[bool], object]) -> Callable[[Event], None]:
    """A checkbox's callback: `from_browser`, for booleans only."""

    def handler(event: Event) -> None:
        value = event.target.value
        if isinstance(value, bool):
            apply(value)

    return acting(p, handler)
