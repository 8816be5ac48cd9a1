"""UBX CFG-VALSET for the receiver's rates, sent at start when ``inputs.gnss.configure_rates``.

Keys (u-blox F9 interface description): ``CFG-RATE-MEAS`` (ms between navigation solutions),
``CFG-MSGOUT-UBX_NAV_PVT_<port>`` and ``CFG-MSGOUT-UBX_NAV_HPPOSLLH_<port>`` (output every N
solutions on that receiver port). Written to the RAM layer only, so a power cycle of the receiver
returns it to its own saved configuration. The receiver answers ACK-ACK / ACK-NAK; the daemon
counts the answers (``gnss.cfg_ack`` / ``gnss.cfg_nak``) but does not wait for them.
"""

from __future__ import annotations

from pyubx2 import UBXMessage

LAYER_RAM = 1


def valset_rates(receiver_port: str, meas_rate_ms: int, nav_pvt_rate: int, nav_hpposllh_rate: int) -> bytes:
    """One CFG-VALSET frame setting the solution period and the two messages' output rates."""
    if receiver_port not in ("UART1", "UART2", "USB"):
        raise ValueError(f"receiver_port {receiver_port!r} is not UART1, UART2 or USB")
    cfg = [
        ("CFG_RATE_MEAS", int(meas_rate_ms)),
        (f"CFG_MSGOUT_UBX_NAV_PVT_{receiver_port}", int(nav_pvt_rate)),
        (f"CFG_MSGOUT_UBX_NAV_HPPOSLLH_{receiver_port}", int(nav_hpposllh_rate)),
    ]
    return UBXMessage.config_set(LAYER_RAM, 0, cfg).serialize()
