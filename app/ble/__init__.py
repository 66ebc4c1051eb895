"""Live acquisition from Xsens/Movella DOT sensors over Bluetooth Low Energy.

The DOT protocol, pure (bytes in, typed values out): `gatt` (UUIDs, advertisements, addresses,
`PayloadError`), `measurement`, `configuration` (device info, control, report; battery),
`messages` (the message service's sync). The acquisition: `acquisition` (`DotSource`, on the BLE
stack described by `transport`: bleak, or an emulation).
"""
