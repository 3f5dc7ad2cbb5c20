#!/usr/bin/env python3
"""A third-party CANopen master against clampd's emulated robot (issue 22 item 4): python-canopen's
RemoteNode, its object dictionary read from the drive's EDS, brings a CiA 402 drive of
`clampd-emu` up by SDO the way a generic master does, and sends the emulated F/T sensor a value
outside its documented range.

Usage: canopen_drive_master.py <drive interface> <drive node> <eds> <F/T interface> <F/T node>

Prints "ready" once it listens, then one "key value" line a result:
  bootup 1                  the drive's boot-up after an NMT reset node
  device_type <hex>         SDO upload 0x1000 (through the EDS's object)
  identity <vendor> <product>  0x1018:01, 0x1018:02 (hex)
  statusword <hex>          0x6041 after the boot-up, before any SYNC
  position <counts>         0x6064 before any SYNC
  mode_abort <hex>          the abort code of a download 0x6060 = 1 (profile position)
  mode_display <n>          0x6061 after a download 0x6060 = 8 (CSP)
  cw <cw hex> <sw hex>      0x6041 after each download of 0x6040 (0x06, 0x07, 0x0F, 0x00)
  ft_abort <hex>            the abort code of a download 0x2020 = 7 to the F/T sensor
  heartbeat <state>         the drive's heartbeat state after NMT start
and "done" last. A failure raises (non-zero exit, traceback on stderr).
"""
import sys
import threading
import time

import canopen
from canopen.sdo.exceptions import SdoAbortedError

# A failure bound for a loaded guest, not a speed requirement.
TIMEOUT_S = 60.0


def say(key, value):
    print(f"{key} {value}", flush=True)


def main():
    if len(sys.argv) != 6:
        sys.exit("usage: canopen_drive_master.py <iface> <node> <eds> <ft iface> <ft node>")
    iface, node_id, eds, ft_iface, ft_node = (
        sys.argv[1], int(sys.argv[2], 0), sys.argv[3], sys.argv[4], int(sys.argv[5], 0))
    net = canopen.Network()
    net.connect(interface="socketcan", channel=iface)
    drive = canopen.RemoteNode(node_id, eds)
    drive.sdo.RESPONSE_TIMEOUT = TIMEOUT_S
    net.add_node(drive)
    ft_net = net
    if ft_iface != iface:
        ft_net = canopen.Network()
        ft_net.connect(interface="socketcan", channel=ft_iface)
    ft = canopen.RemoteNode(ft_node, canopen.ObjectDictionary())
    ft.sdo.RESPONSE_TIMEOUT = TIMEOUT_S
    ft_net.add_node(ft)
    say("ready", 1)
    try:
        # Listen for the boot-up before the reset: the emulated drive answers within a
        # millisecond, before python-canopen's wait_for_bootup (which forgets what came before
        # it was called) would start listening.
        booted = threading.Event()
        net.subscribe(0x700 + node_id, lambda _id, data, _t: data[:1] == b"\x00" and booted.set())
        drive.nmt.send_command(0x81)  # reset node
        if not booted.wait(TIMEOUT_S):
            raise RuntimeError(f"no boot-up of node {node_id} within {TIMEOUT_S} s of the reset")
        say("bootup", 1)
        say("device_type", f"{drive.sdo[0x1000].raw:#010x}")
        say("identity", f"{drive.sdo[0x1018][1].raw:#x} {drive.sdo[0x1018][2].raw:#x}")
        say("statusword", f"{drive.sdo[0x6041].raw:#06x}")
        say("position", drive.sdo[0x6064].raw)
        try:
            drive.sdo[0x6060].raw = 1
            say("mode_abort", "none")
        except SdoAbortedError as e:
            say("mode_abort", f"{e.code:#010x}")
        drive.sdo[0x6060].raw = 8
        say("mode_display", drive.sdo[0x6061].raw)
        for cw in (0x06, 0x07, 0x0F, 0x00):
            drive.sdo[0x6040].raw = cw
            say("cw", f"{cw:#04x} {drive.sdo[0x6041].raw:#06x}")
        try:
            ft.sdo.download(0x2020, 0, bytes([7]))
            say("ft_abort", "none")
        except SdoAbortedError as e:
            say("ft_abort", f"{e.code:#010x}")
        drive.sdo[0x1017].raw = 100
        drive.nmt.send_command(0x01)  # start
        t0 = time.monotonic()
        drive.nmt.wait_for_heartbeat(TIMEOUT_S)
        while drive.nmt.state != "OPERATIONAL" and time.monotonic() - t0 < TIMEOUT_S:
            drive.nmt.wait_for_heartbeat(TIMEOUT_S)
        say("heartbeat", drive.nmt.state)
        say("done", 1)
    finally:
        net.disconnect()
        if ft_net is not net:
            ft_net.disconnect()


if __name__ == "__main__":
    main()
