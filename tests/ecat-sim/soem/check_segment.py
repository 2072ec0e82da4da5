"""An independent EtherCAT master (SOEM, through pysoem) against the simulated segment.

    python check_segment.py IFACE

Discovers the slaves, reads their identities from the EEPROM and over CoE, maps the process
data as SOEM does (from the PDO assignment objects), goes to OP, enables every drive through
the CiA 402 state machine by PDO, and checks the working counter of every exchange. Prints one
JSON object; exits non-zero (with the reason on stderr) when the segment does not answer as slave
controllers do.
"""
import json
import struct
import sys
import time

import pysoem


# Trident's process data (server/ethercat/src/pdo.rs): (object, bits).
RX_ENTRIES = [(0x6040, 16), (0x6071, 16), (0x6060, 8)]
TX_ENTRIES = [(0x6041, 16), (0x6064, 32), (0x606C, 32), (0x6077, 16), (0x603F, 16), (0x6061, 8)]


def fail(why):
    print(f"check_segment: {why}", file=sys.stderr)
    sys.exit(1)


def main(iface):
    master = pysoem.Master()
    master.open(iface)
    try:
        n = master.config_init()
        if n != 3:
            fail(f"{n} slaves found, expected 3")
        report = {"slaves": []}
        for s in master.slaves:
            vendor = struct.unpack("<I", s.sdo_read(0x1018, 1))[0]
            product = struct.unpack("<I", s.sdo_read(0x1018, 2))[0]
            serial = struct.unpack("<I", s.sdo_read(0x1018, 4))[0]
            device_type = struct.unpack("<I", s.sdo_read(0x1000, 0))[0]
            modes = struct.unpack("<I", s.sdo_read(0x6502, 0))[0]
            if (vendor, product) != (s.man, s.id):
                fail(f"{s.name}: CoE identity {vendor:#x}/{product:#x}, EEPROM {s.man:#x}/{s.id:#x}")
            # Cyclic synchronous torque, and the mapping Trident uses, written by SDO in PRE-OP
            # (SOEM's config_map then reads the assignment back).
            s.sdo_write(0x6060, 0, struct.pack("<b", 10))
            for assign, pdo, entries in (
                (0x1C12, 0x1600, RX_ENTRIES),
                (0x1C13, 0x1A00, TX_ENTRIES),
            ):
                s.sdo_write(assign, 0, struct.pack("<B", 0))
                s.sdo_write(pdo, 0, struct.pack("<B", 0))
                for sub, (index, bits) in enumerate(entries, start=1):
                    s.sdo_write(pdo, sub, struct.pack("<I", index << 16 | bits))
                s.sdo_write(pdo, 0, struct.pack("<B", len(entries)))
                s.sdo_write(assign, 1, struct.pack("<H", pdo))
                s.sdo_write(assign, 0, struct.pack("<B", 1))
            report["slaves"].append({
                "name": s.name, "vendor_id": vendor, "product_code": product, "serial": serial,
                "device_type": device_type, "modes": modes,
            })
        io_bytes = master.config_map()
        for s in master.slaves:
            if len(s.output) != 5 or len(s.input) != 15:
                fail(f"{s.name}: mapped {len(s.output)} output and {len(s.input)} input bytes")
        if master.state_check(pysoem.SAFEOP_STATE, 500_000) != pysoem.SAFEOP_STATE:
            master.read_state()
            fail("not all slaves reached SAFE-OP: " + ", ".join(
                f"{s.name} {s.state:#x} AL {s.al_status:#x}" for s in master.slaves))
        expected_wkc = master.expected_wkc
        master.send_processdata()
        master.receive_processdata(2000)
        master.state = pysoem.OP_STATE
        master.write_state()
        for _ in range(200):
            master.send_processdata()
            master.receive_processdata(2000)
            if master.state_check(pysoem.OP_STATE, 5000) == pysoem.OP_STATE:
                break
        else:
            fail("not all slaves reached OP")
        # Enable every drive by PDO: shutdown (6), switch on (7), enable operation (15).
        bad_wkc = 0
        cycles = 0
        statuswords = []
        for controlword in [0x06] * 20 + [0x07] * 20 + [0x0F] * 40 + [0x00] * 20:
            for s in master.slaves:
                s.output = struct.pack("<HhB", controlword, 0, 10)
            master.send_processdata()
            wkc = master.receive_processdata(5000)
            cycles += 1
            if wkc != expected_wkc:
                bad_wkc += 1
            statuswords.append([struct.unpack("<H", s.input[:2])[0] for s in master.slaves])
            time.sleep(0.002)
        enabled = [all(sw & 0x6F == 0x27 for sw in row) for row in statuswords]
        if not any(enabled):
            fail(f"the drives never reached operation enabled: last statuswords {statuswords[-21]}")
        if not all(sw & 0x4F == 0x40 for sw in statuswords[-1]):
            fail(f"disable voltage did not reach switch on disabled: {statuswords[-1]}")
        report.update({"io_bytes": io_bytes, "expected_wkc": expected_wkc, "cycles": cycles,
                       "bad_wkc": bad_wkc, "enabled_cycles": sum(enabled)})
        master.state = pysoem.INIT_STATE
        master.write_state()
        print(json.dumps(report))
    finally:
        master.close()


if __name__ == "__main__":
    main(sys.argv[1])
