#!/usr/bin/env python3
"""Records the frames the third-party Python `canopen` package (SDO client of a RemoteNode and
SDO server of a LocalNode) exchanges over a python-can virtual bus, for replay against
can_protocol's SDO server and client (tests/interop.rs).

Usage: pip install canopen==2.4.1 python-can==4.6.1; python3 record_sdo.py > sdo_vectors.txt

Output: one block per transfer:
    # <name> <op> <index hex> <sub hex> [<value hex>]   (op: upload | download)
    <id hex>#<data hex>                                 (every frame, in bus order)
    = ok <result hex> | = abort <code hex>
"""
import sys
import time

import can
import canopen
from canopen import objectdictionary as odmod
from canopen.objectdictionary import datatypes as dt
from canopen.sdo.exceptions import SdoAbortedError

NODE = 5
CHANNEL = "clampd-interop"


def var(name, index, sub, data_type, access, default):
    v = odmod.ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    v.value = default
    return v


def build_od():
    od = odmod.ObjectDictionary()
    od.add_object(var("device type", 0x1000, 0, dt.UNSIGNED32, "ro", 0x00020192))
    od.add_object(var("device name", 0x1008, 0, dt.VISIBLE_STRING, "const", "clampd interop drive"))
    od.add_object(var("heartbeat time", 0x1017, 0, dt.UNSIGNED16, "rw", 100))
    od.add_object(var("modes of operation", 0x6060, 0, dt.INTEGER8, "rw", 0))
    od.add_object(var("target position", 0x607A, 0, dt.INTEGER32, "rw", 0))
    od.add_object(var("scratch string", 0x2001, 0, dt.VISIBLE_STRING, "rw", ""))
    return od


class Recorder(can.Listener):
    def __init__(self):
        self.frames = []

    def on_message_received(self, msg):
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


def main():
    server_bus = can.Bus(interface="virtual", channel=CHANNEL, receive_own_messages=False)
    client_bus = can.Bus(interface="virtual", channel=CHANNEL, receive_own_messages=False)
    tap_bus = can.Bus(interface="virtual", channel=CHANNEL, receive_own_messages=False)
    rec = Recorder()
    notifier = can.Notifier(tap_bus, [rec])

    server_net = canopen.Network(server_bus)
    server_net.connect()
    local = canopen.LocalNode(NODE, build_od())
    server_net.add_node(local)

    client_net = canopen.Network(client_bus)
    client_net.connect()
    remote = canopen.RemoteNode(NODE, build_od())
    client_net.add_node(remote)
    remote.sdo.RESPONSE_TIMEOUT = 2.0

    out = sys.stdout
    cases = [
        ("expedited_upload_u32", "upload", 0x1000, 0, None),
        ("expedited_download_i32", "download", 0x607A, 0, (-123456).to_bytes(4, "little", signed=True)),
        ("expedited_upload_i32", "upload", 0x607A, 0, None),
        ("expedited_download_i8", "download", 0x6060, 0, bytes([8])),
        ("expedited_download_u16", "download", 0x1017, 0, (50).to_bytes(2, "little")),
        ("segmented_upload_string", "upload", 0x1008, 0, None),
        ("segmented_download_string", "download", 0x2001, 0, b"hello clampd, segmented!"),
        ("segmented_upload_written_string", "upload", 0x2001, 0, None),
        ("abort_upload_missing_object", "upload", 0x5555, 0, None),
        ("abort_download_read_only", "download", 0x1000, 0, (1).to_bytes(4, "little")),
    ]
    for name, op, index, sub, value in cases:
        time.sleep(0.05)
        rec.frames.clear()
        result = None
        try:
            if op == "upload":
                result = ("ok", remote.sdo.upload(index, sub))
            else:
                remote.sdo.download(index, sub, value, force_segment=len(value) > 4)
                result = ("ok", b"")
        except SdoAbortedError as e:
            result = ("abort", e.code)
        time.sleep(0.05)
        header = f"# {name} {op} {index:04X} {sub:02X}"
        if value is not None:
            header += f" {value.hex().upper()}"
        print(header, file=out)
        for fid, data in rec.frames:
            print(f"{fid:03X}#{data.hex().upper()}", file=out)
        if result[0] == "ok":
            print(f"= ok {result[1].hex().upper()}", file=out)
        else:
            print(f"= abort {result[1]:08X}", file=out)
    notifier.stop()
    for b in (server_bus, client_bus, tap_bus):
        b.shutdown()


if __name__ == "__main__":
    main()
