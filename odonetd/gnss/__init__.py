"""GNSS input: fixes, and the UBX stream from a u-blox receiver."""
