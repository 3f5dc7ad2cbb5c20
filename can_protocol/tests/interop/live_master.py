#!/usr/bin/env python3
"""Live interop peer for tests/interop_live.rs: the Python `canopen` package as the CANopen
master of a can_protocol `Device`, bridged over stdin/stdout.

Frames travel as text lines: the Rust test writes "ID#HEX" lines (frames from its device) to our
stdin; we print "F ID#HEX" for every frame the Python master sends. Results are printed as
"R <key> <value>" lines, then "done". The master, in order: waits for the boot-up, reads 0x1000
and 0x1008 over SDO, remaps TPDO1 with its PDO API (pdo.read() then save(): 0x2000 u16 and 0x2001
i32, transmission type 1), writes 0x2001 over SDO, starts the node, sends SYNCs and reports the
TPDO values it decoded, then tries a bad write (0x1000 is read-only) and reports the abort code.
"""
import sys
import threading

import can
import canopen
from canopen.objectdictionary import ODRecord, ODVariable, ObjectDictionary, datatypes as dt
from canopen.sdo.exceptions import SdoAbortedError

NODE = 9
CHANNEL = "clampd-live-interop"


def var(name, index, sub, data_type, access, default=0):
    v = ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    return v


def record(name, index, subs):
    r = ODRecord(name, index)
    for sub, (n, t, a) in subs.items():
        r.add_member(var(n, index, sub, t, a))
    return r


def device_od():
    od = ObjectDictionary()
    od.add_object(var("Device type", 0x1000, 0, dt.UNSIGNED32, "ro"))
    od.add_object(var("Manufacturer device name", 0x1008, 0, dt.VISIBLE_STRING, "const", ""))
    od.add_object(var("Producer heartbeat time", 0x1017, 0, dt.UNSIGNED16, "rw"))
    for n in range(4):
        od.add_object(record(f"TPDO{n + 1} communication", 0x1800 + n, {
            0: ("Highest sub-index", dt.UNSIGNED8, "const"),
            1: ("COB-ID", dt.UNSIGNED32, "rw"),
            2: ("Transmission type", dt.UNSIGNED8, "rw"),
            3: ("Inhibit time", dt.UNSIGNED16, "rw"),
            5: ("Event timer", dt.UNSIGNED16, "rw"),
        }))
        od.add_object(record(f"TPDO{n + 1} mapping", 0x1A00 + n, {
            0: ("Number of entries", dt.UNSIGNED8, "rw"),
            **{s: (f"Entry {s}", dt.UNSIGNED32, "rw") for s in range(1, 9)},
        }))
        od.add_object(record(f"RPDO{n + 1} communication", 0x1400 + n, {
            0: ("Highest sub-index", dt.UNSIGNED8, "const"),
            1: ("COB-ID", dt.UNSIGNED32, "rw"),
            2: ("Transmission type", dt.UNSIGNED8, "rw"),
            3: ("Inhibit time", dt.UNSIGNED16, "rw"),
            5: ("Event timer", dt.UNSIGNED16, "rw"),
        }))
        od.add_object(record(f"RPDO{n + 1} mapping", 0x1600 + n, {
            0: ("Number of entries", dt.UNSIGNED8, "rw"),
            **{s: (f"Entry {s}", dt.UNSIGNED32, "rw") for s in range(1, 9)},
        }))
    od.add_object(var("Test value", 0x2000, 0, dt.UNSIGNED16, "rw"))
    od.add_object(var("Signed value", 0x2001, 0, dt.INTEGER32, "rw"))
    return od


def out(line):
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


class Forward(can.Listener):
    def on_message_received(self, msg):
        out(f"F {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}")


def main():
    master_bus = can.Bus(interface="virtual", channel=CHANNEL, receive_own_messages=False)
    bridge = can.Bus(interface="virtual", channel=CHANNEL, receive_own_messages=False)
    notifier = can.Notifier(bridge, [Forward()])

    def pump_stdin():
        for line in sys.stdin:
            line = line.strip()
            if "#" not in line:
                continue
            fid, data = line.split("#", 1)
            bridge.send(can.Message(arbitration_id=int(fid, 16), data=bytes.fromhex(data),
                                    is_extended_id=False))

    threading.Thread(target=pump_stdin, daemon=True).start()
    network = canopen.Network(master_bus)
    network.connect()
    node = canopen.RemoteNode(NODE, device_od())
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 2.0

    # The Rust side starts the device (boot-up) a moment after reading "ready".
    out("ready")
    node.nmt.wait_for_bootup(10)
    out("R bootup ok")
    out(f"R devtype {node.sdo.upload(0x1000, 0).hex()}")
    out(f"R name {node.sdo.upload(0x1008, 0).decode()}")
    node.tpdo.read(from_od=False)
    tpdo = node.tpdo[1]
    tpdo.clear()
    tpdo.add_variable(0x2000)
    tpdo.add_variable(0x2001)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    out("R tpdo_saved ok")
    node.sdo.download(0x2001, 0, (-123456).to_bytes(4, "little", signed=True))
    node.nmt.state = "OPERATIONAL"
    got = None
    for _ in range(20):
        network.sync.transmit()
        if tpdo.wait_for_reception(0.2) is not None:
            got = (tpdo["Test value"].raw, tpdo["Signed value"].raw)
            break
    out(f"R tpdo {got[0]} {got[1]}" if got else "R tpdo none")
    try:
        node.sdo.download(0x1000, 0, (1).to_bytes(4, "little"))
        out("R readonly none")
    except SdoAbortedError as e:
        out(f"R readonly {e.code:08X}")
    out("done")
    notifier.stop()
    master_bus.shutdown()
    bridge.shutdown()


if __name__ == "__main__":
    main()
