"""Live acquisition from Xsens/Movella DOT sensors over Bluetooth Low Energy."""
