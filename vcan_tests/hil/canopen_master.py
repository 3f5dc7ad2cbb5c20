#!/usr/bin/env python3
"""A third-party CANopen master for the HIL interop tests: python-canopen's RemoteNode (SDO
client, NMT master, heartbeat consumer) talking to a device on a SocketCAN interface.

Usage: canopen_master.py <interface> <node-id>

Prints "ready" once it listens, then waits for the device's boot-up, and prints one
"key value" line a result:
  bootup 1                        boot-up message seen
  device_type <u32 decimal>       SDO upload 0x1000:00
  name <string>                   SDO upload 0x1008:00 (segmented when longer than 4 bytes)
  readback <hex>                  0x2000:00 after an SDO download of 0xBEEF
  abort <hex code>                SDO upload of the nonexistent 0x3000:00
  heartbeat <state>               the state in the first heartbeat after NMT start
and "done" last. Any failure raises (non-zero exit, traceback on stderr).
"""
import sys
import threading

import canopen
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo.exceptions import SdoAbortedError

# A failure bound for a guest running under TCG, not a speed requirement.
TIMEOUT_S = 60.0


def say(key, value):
    print(f"{key} {value}", flush=True)


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: canopen_master.py <interface> <node-id>")
    interface, node_id = sys.argv[1], int(sys.argv[2], 0)
    network = canopen.Network()
    network.connect(interface="socketcan", channel=interface)
    node = network.add_node(node_id, ObjectDictionary())
    node.sdo.RESPONSE_TIMEOUT = 10.0
    # Listen for the boot-up before saying "ready": python-canopen's wait_for_bootup forgets a
    # boot-up that came before it was called, and the device boots as soon as it reads "ready"
    # (seen failing once in a full HIL run, 2026-12-25).
    booted = threading.Event()
    network.subscribe(0x700 + node_id, lambda _id, data, _t: data[:1] == b"\x00" and booted.set())
    print("ready", flush=True)
    try:
        if not booted.wait(TIMEOUT_S):
            raise RuntimeError(f"no boot-up of node {node_id} within {TIMEOUT_S} s")
        say("bootup", 1)
        say("device_type", int.from_bytes(node.sdo.upload(0x1000, 0), "little"))
        say("name", node.sdo.upload(0x1008, 0).decode())
        node.sdo.download(0x2000, 0, (0xBEEF).to_bytes(2, "little"))
        say("readback", node.sdo.upload(0x2000, 0).hex())
        try:
            node.sdo.upload(0x3000, 0)
            say("abort", "none")
        except SdoAbortedError as e:
            say("abort", f"{e.code:08x}")
        node.nmt.state = "OPERATIONAL"
        # The first heartbeat may predate the command: wait for one that reflects it.
        state = None
        for _ in range(20):
            state = node.nmt.wait_for_heartbeat(TIMEOUT_S)
            if state == "OPERATIONAL":
                break
        say("heartbeat", state)
        print("done", flush=True)
    finally:
        network.disconnect()


if __name__ == "__main__":
    main()
