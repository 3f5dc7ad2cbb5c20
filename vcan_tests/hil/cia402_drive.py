#!/usr/bin/env python3
"""A third-party CiA 402 drive for the HIL suite: a python-canopen LocalNode whose object dictionary
is built from an EDS file (the one clampd's configuration names for the joint), on a SocketCAN
interface, with the drive behaviour written here, not in clampd's code:

- NMT: boot-up after power-on and after every reset command (python-canopen's LocalNode changes
  its state on a reset but sends no boot-up; a device must), reset application clears every
  written value, reset communication those of 0x1000-0x1FFF; heartbeat per 0x1017.
- PDOs as the master maps them by SDO (0x1400-0x1403 / 0x1600-0x1603 receive, 0x1800-0x1803 /
  0x1A00-0x1A03 transmit; synchronous transmission types only, the mapping read at NMT start):
  RPDOs are latched and applied at the next SYNC, TPDOs sent after every SYNC in Operational.
- CiA 402 device state machine on the controlword (transitions 2-16, quick stop, fault reset on the
  rising edge of bit 7) in every NMT state with SDO access, as the profile allows; statusword with
  bit 9 (remote) and bit 4 (voltage enabled).
- Cyclic synchronous position (0x6060 = 8 only, others aborted 0x06090030): an ideal servo, the
  position actual (0x6064) takes the target (0x607A) at each SYNC in Operation enabled; in Quick
  stop active it holds. 0x6062 follows the demand, 0x6078 reads 0.
- Heartbeat consumer (0x1016:01): when the consumed node's heartbeat stops for the consumer time,
  a drive in Operation enabled reacts per 0x6007 (1 = fault, 2 = disable voltage, 3 = quick stop;
  the reaction to 3 holds per 0x605A).

Usage: cia402_drive.py <interface> <node-id> <eds> [<initial position counts> [<index>:<sub>=<value> ...]]
  Each <index>:<sub>=<value> (hex index and sub, a decimal or 0x value) is a parameter the drive
  keeps in its non-volatile memory (its commissioning, e.g. 6075:0=1500 the motor's rated current
  in mA): it survives both NMT resets and is what an SDO read returns until the master writes it.
Prints "ready" once on the bus, then one line for each NMT state change ("nmt OPERATIONAL"), each
CiA 402 state change ("state OPERATION_ENABLED"), each mode change ("mode 8"), the first SYNC in
Operational ("sync"), and every 100 SYNCs ("syncs N position P"); exits when stdin closes.
"""
import struct
import sys
import threading
import time

import canopen
from canopen.sdo import SdoAbortedError

NRTSO, SOD, RTSO, SO, OE, QSA, FRA, FAULT = (
    "NOT_READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED", "READY_TO_SWITCH_ON", "SWITCHED_ON",
    "OPERATION_ENABLED", "QUICK_STOP_ACTIVE", "FAULT_REACTION_ACTIVE", "FAULT")
STATUS_BITS = {NRTSO: 0x0000, SOD: 0x0040, RTSO: 0x0021, SO: 0x0023, OE: 0x0027, QSA: 0x0007,
               FRA: 0x000F, FAULT: 0x0008}
REMOTE = 0x0200
VOLTAGE_ENABLED = 0x0010
MODE_CSP = 8

SIZES = {0x0001: 1, 0x0002: 1, 0x0003: 2, 0x0004: 4, 0x0005: 1, 0x0006: 2, 0x0007: 4}


def say(line):
    print(line, flush=True)


class Drive:
    def __init__(self, network, node_id, eds, position, stored=()):
        self.network = network
        self.node = canopen.LocalNode(node_id, eds)
        self.id = node_id
        self.lock = threading.RLock()
        self.state = SOD
        self.controlword = 0
        self.mode = 0
        self.position = position
        self.target = position
        self.rpdo_latched = {}
        self.rx_maps = []
        self.tx_maps = []
        self.operational = False
        self.synced = 0
        self.consumer = None
        self.consumer_last = None
        self.node.add_write_callback(self.on_write)
        self.node.add_read_callback(self.on_read)
        network.add_node(self.node)
        network.subscribe(0x000, self.on_nmt)
        network.subscribe(0x080, self.on_sync)
        self.nmt_state = None
        # Commissioned parameters: the dictionary's values after power-on and after any reset.
        for index, sub, value in stored:
            obj = self.node.object_dictionary[index]
            if not isinstance(obj, canopen.objectdictionary.ODVariable):
                obj = obj[sub]
            obj.default = value

    # --- object access --------------------------------------------------------------------------
    def on_read(self, index, subindex, od):
        with self.lock:
            if index == 0x6041:
                return self.statusword()
            if index == 0x6064 or index == 0x6062:
                return self.position
            if index == 0x6061:
                return self.mode
            if index == 0x6078 or index == 0x6077:
                return 0
        return None

    def on_write(self, index, subindex, od, data):
        with self.lock:
            if index == 0x6060:
                (mode,) = struct.unpack("<b", bytes(data))
                if mode != MODE_CSP:
                    # 0x06090030: value range of parameter exceeded (0x6502 offers CSP only).
                    raise SdoAbortedError(0x06090030)
                if mode != self.mode:
                    self.mode = mode
                    say(f"mode {mode}")
            elif index == 0x6040:
                (cw,) = struct.unpack("<H", bytes(data))
                self.apply_controlword(cw)
            elif index == 0x607A:
                (self.target,) = struct.unpack("<i", bytes(data))
            elif index == 0x1016 and subindex == 1:
                (v,) = struct.unpack("<I", bytes(data))
                node, ms = (v >> 16) & 0x7F, v & 0xFFFF
                self.consumer = (node, ms / 1000.0) if node and ms else None
                self.consumer_last = None

    def value(self, index, subindex, fmt, default=0):
        try:
            raw = self.node.get_data(index, subindex)
        except SdoAbortedError:
            return default
        return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]

    # --- CiA 402 -----------------------------------------------------------------------------------
    def statusword(self):
        s = STATUS_BITS[self.state] | REMOTE
        if self.state in (RTSO, SO, OE, QSA):
            s |= VOLTAGE_ENABLED
        return s

    def set_state(self, state):
        if state != self.state:
            self.state = state
            say(f"state {state}")

    def apply_controlword(self, cw):
        rising_reset = (cw & 0x80) and not (self.controlword & 0x80)
        self.controlword = cw
        st = self.state
        if st == FAULT:
            if rising_reset:
                self.set_state(SOD)
            return
        if cw & 0x82 == 0x00:  # disable voltage
            if st in (RTSO, SO, OE, QSA):
                self.set_state(SOD)
            return
        if cw & 0x86 == 0x02:  # quick stop
            if st in (RTSO, SO):
                self.set_state(SOD)
            elif st == OE:
                self.set_state(QSA)
            return
        if cw & 0x87 == 0x06:  # shutdown
            if st in (SOD, SO, OE):
                self.set_state(RTSO)
            return
        if cw & 0x8F == 0x07:  # switch on / disable operation
            if st in (RTSO, OE):
                self.set_state(SO)
            return
        if cw & 0x8F == 0x0F:  # enable operation (switch on + enable from Ready: 3 then 4)
            if st in (SO, RTSO):
                self.target = self.position
                self.set_state(OE)
            elif st == QSA and self.value(0x605A, 0, "<h", 6) in (5, 6, 7, 8):
                self.target = self.position
                self.set_state(OE)

    # --- NMT ------------------------------------------------------------------------------------
    def boot(self):
        # Boot-up (0x700 + id, [0x00]) then Pre-operational, as after power-on.
        self.node.nmt.send_command(0x81)
        self.node.nmt.send_command(0x80)
        self.report_nmt()

    def on_nmt(self, can_id, data, timestamp):
        if len(data) < 2 or data[1] not in (0, self.id):
            return
        cmd = data[0]
        with self.lock:
            if cmd in (0x81, 0x82):
                lo, hi = (0x1000, 0x1FFF) if cmd == 0x82 else (0x0000, 0xFFFF)
                for index in [i for i in self.node.data_store if lo <= i <= hi]:
                    del self.node.data_store[index]
                if cmd == 0x81:
                    self.mode = 0
                    self.set_state(SOD)
                self.operational = False
                self.consumer = None
                self.boot()
                return
            if cmd == 0x01:
                self.start_pdos()
            elif cmd in (0x02, 0x80):
                self.operational = False
        self.report_nmt()

    def report_nmt(self):
        st = self.node.nmt.state
        if st != self.nmt_state:
            self.nmt_state = st
            say(f"nmt {st}")

    def read_maps(self, comm, mapping):
        maps = []
        for k in range(4):
            cob = self.value(comm + k, 1, "<I", 0x8000_0000)
            if cob & 0x8000_0000:
                continue
            n = self.value(mapping + k, 0, "<B", 0)
            entries = []
            for s in range(1, n + 1):
                m = self.value(mapping + k, s, "<I", 0)
                entries.append((m >> 16, (m >> 8) & 0xFF, (m & 0xFF) // 8))
            maps.append((cob & 0x7FF, entries))
        return maps

    def start_pdos(self):
        self.rx_maps = self.read_maps(0x1400, 0x1600)
        self.tx_maps = self.read_maps(0x1800, 0x1A00)
        for cob, _ in self.rx_maps:
            self.network.subscribe(cob, self.on_rpdo)
        self.operational = True

    def on_rpdo(self, can_id, data, timestamp):
        with self.lock:
            self.rpdo_latched[can_id] = bytes(data)

    def on_sync(self, can_id, data, timestamp):
        with self.lock:
            if not self.operational:
                return
            for cob, entries in self.rx_maps:
                raw = self.rpdo_latched.pop(cob, None)
                if raw is None:
                    continue
                at = 0
                for index, sub, size in entries:
                    chunk = raw[at : at + size]
                    at += size
                    if len(chunk) < size:
                        break
                    if index == 0x6040:
                        self.apply_controlword(struct.unpack("<H", chunk)[0])
                    elif index == 0x607A:
                        self.target = struct.unpack("<i", chunk)[0]
            if self.state == OE and self.mode == MODE_CSP:
                self.position = self.target
            frames = []
            for cob, entries in self.tx_maps:
                out = b""
                for index, sub, size in entries:
                    v = self.on_read(index, sub, None)
                    if v is None:
                        try:
                            out += self.node.get_data(index, sub)[:size]
                        except SdoAbortedError:
                            out += bytes(size)
                        continue
                    fmt = {1: "<b", 2: "<H" if index == 0x6041 else "<h", 4: "<i"}[size]
                    out += struct.pack(fmt, v)
                frames.append((cob, out))
            self.synced += 1
            first = self.synced == 1
            every = self.synced % 100 == 0
        for cob, out in frames:
            self.network.send_message(cob, out)
        if first:
            say("sync")
        if every:
            say(f"syncs {self.synced} position {self.position}")

    # --- heartbeat consumer ---------------------------------------------------------------------
    def on_heartbeat(self, can_id, data, timestamp):
        with self.lock:
            if self.consumer and can_id == 0x700 + self.consumer[0]:
                self.consumer_last = time.monotonic()

    def watch_consumer(self):
        while True:
            time.sleep(0.01)
            with self.lock:
                if not self.consumer or self.consumer_last is None:
                    continue
                if time.monotonic() - self.consumer_last <= self.consumer[1]:
                    continue
                self.consumer_last = None
                say("heartbeat consumer timeout")
                if self.state == OE:
                    reaction = self.value(0x6007, 0, "<h", 1)
                    if reaction == 3:
                        self.set_state(QSA)
                    elif reaction == 2:
                        self.set_state(SOD)
                    elif reaction == 1:
                        self.set_state(FAULT)


def main():
    if len(sys.argv) < 4:
        sys.exit("usage: cia402_drive.py <interface> <node-id> <eds> [<initial position counts> [<index>:<sub>=<value> ...]]")
    interface, node_id, eds = sys.argv[1], int(sys.argv[2], 0), sys.argv[3]
    position = int(sys.argv[4], 0) if len(sys.argv) > 4 else 0
    stored = []
    for arg in sys.argv[5:]:
        try:
            where, value = arg.split("=", 1)
            index, sub = where.split(":", 1)
            stored.append((int(index, 16), int(sub, 16), int(value, 0)))
        except ValueError:
            sys.exit(f"cia402_drive.py: {arg!r} is not <index>:<sub>=<value>")
    network = canopen.Network()
    network.connect(interface="socketcan", channel=interface)
    drive = Drive(network, node_id, eds, position, stored)
    for node in range(1, 128):
        network.subscribe(0x700 + node, drive.on_heartbeat)
    threading.Thread(target=drive.watch_consumer, daemon=True).start()
    drive.boot()
    say("ready")
    try:
        sys.stdin.read()
    finally:
        drive.node.nmt.stop_heartbeat()
        network.disconnect()


if __name__ == "__main__":
    main()
