#!/usr/bin/env python3
"""A third-party CANopen device for the HIL interop tests: a python-canopen LocalNode (SDO server,
NMT slave, heartbeat producer) on a SocketCAN interface.

Usage: canopen_node.py <interface> <node-id>

Object dictionary:
  0x1000:00 device type      UNSIGNED32 const 0x00020192 (CiA 402 drive)
  0x1008:00 device name      VISIBLE_STRING const "clampd-hil-node" (15 bytes: segmented upload)
  0x1017:00 heartbeat time   UNSIGNED16 rw 0 (ms; writing it starts or stops the heartbeat)
  0x2000:00 test value       UNSIGNED16 rw 0x1234
  0x2001:00 signed value     INTEGER32  rw -5

Prints "ready" once it is on the bus and "write XXXX:SS <hex data>" for every SDO download it
accepted; exits when stdin closes (the test's handle on its lifetime).
"""
import sys

import canopen
from canopen.objectdictionary import ODVariable, ObjectDictionary, datatypes


def variable(index, name, data_type, access, default):
    var = ODVariable(name, index, 0)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    return var


def object_dictionary():
    od = ObjectDictionary()
    od.add_object(variable(0x1000, "Device type", datatypes.UNSIGNED32, "const", 0x00020192))
    od.add_object(variable(0x1008, "Manufacturer device name", datatypes.VISIBLE_STRING, "const",
                           "clampd-hil-node"))
    od.add_object(variable(0x1017, "Producer heartbeat time", datatypes.UNSIGNED16, "rw", 0))
    od.add_object(variable(0x2000, "Test value", datatypes.UNSIGNED16, "rw", 0x1234))
    od.add_object(variable(0x2001, "Signed value", datatypes.INTEGER32, "rw", -5))
    return od


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: canopen_node.py <interface> <node-id>")
    interface, node_id = sys.argv[1], int(sys.argv[2], 0)
    network = canopen.Network()
    network.connect(interface="socketcan", channel=interface)
    node = canopen.LocalNode(node_id, object_dictionary())

    def on_write(index, subindex, od, data):
        print(f"write {index:04X}:{subindex:02X} {bytes(data).hex()}", flush=True)

    node.add_write_callback(on_write)
    network.add_node(node)
    # Boot-up (0x700+id, [0x00]) then pre-operational, as a device does after power-on.
    node.nmt.send_command(0x81)
    node.nmt.send_command(0x80)
    print("ready", flush=True)
    try:
        sys.stdin.read()
    finally:
        node.nmt.stop_heartbeat()
        network.disconnect()


if __name__ == "__main__":
    main()
