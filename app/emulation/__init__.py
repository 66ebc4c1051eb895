"""Emulated DOTs for trying legcap without hardware (`legcap live --emulate`) and for the tests.

In process (`dots`) or behind an emulated BlueZ on a private D-Bus (`bluez`, the entry point, with
its `bluez_*` and `dbus_objects` modules; `private_bus`), the latter driven through real bleak. The live path (`legcap.ble`) never imports this package.
"""
