"""The Crazyflie's CRTP packets as its firmware answers them: ports, channels, commands, the
header byte, the table-of-contents entries, and the compressed quaternion of
``stateEstimateZ``.

A CRTP packet is one header byte and up to :data:`MAX_DATA` bytes of data. Over UDP (the
transport of Bitcraze's software-in-the-loop firmware and cflib's ``UdpDriver``) each
datagram is one packet, nothing added. The numbers here are the firmware's (crazyflie-
firmware ``crtp.h``, ``log.c``, ``param_logic.c``, ``supervisor.c``, ``quatcompress.h``);
test/test_crazyflie.py checks each against cflib's own constants, so a cflib that changes
the protocol fails there, not in flight.
"""

from __future__ import annotations

import math
import struct

MAX_DATA = 30
"""Bytes of data after the header in one CRTP packet."""

PROTOCOL_VERSION = 12
"""The CRTP protocol version the virtual Crazyflie reports (firmware 2025.x: the supervisor
port, TOC V2). cflib uses TOC V2 from 4 and the supervisor port from 12."""

# ports (crtp.h)
CONSOLE, PARAM, COMMANDER, MEM, LOGGING, LOCALIZATION = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6
COMMANDER_GENERIC, SETPOINT_HL, SUPERVISOR, PLATFORM, LINKCTRL = 0x7, 0x8, 0x9, 0xD, 0xF

# channels and commands
TOC_CHANNEL = 0
TOC_ITEM_V2, TOC_INFO_V2 = 2, 3
"""TOC commands of version 2 (16-bit element ids), for the log and the param port."""
LOG_SETTINGS, LOG_DATA = 1, 2
LOG_CREATE_V2, LOG_APPEND_V2, LOG_DELETE, LOG_START, LOG_STOP, LOG_RESET = 6, 7, 2, 3, 4, 5
PARAM_READ, PARAM_WRITE, PARAM_MISC = 1, 2, 3
MEM_INFO, MEM_INFO_COUNT = 0, 1
SETPOINT_CHANNEL, META_CHANNEL = 0, 1
TYPE_STOP, TYPE_POSITION = 0, 7
"""Generic commander setpoints: stop the motors; position [m] and yaw [deg], world frame."""
SUPERVISOR_INFO, SUPERVISOR_COMMAND = 0, 1
GET_STATE_BITFIELD, ARM_SYSTEM, EMERGENCY_STOP = 0x0C, 0x01, 0x03
RESPONSE = 0x80
"""Set in a supervisor reply's command byte."""
PLATFORM_COMMAND, VERSION_COMMAND = 0, 1
VERSION_GET_PROTOCOL = 0
LINK_ECHO, LINK_SOURCE = 0, 1
LINK_MAGIC = b'Bitcraze Crazyflie'
"""What the link service's source channel answers (cflib then asks the protocol version)."""
NULL_HEADER = 0xFF
"""An empty packet (port 15, channel 3): a scan's probe and the radio's keep-alive."""

# supervisor.info bits (supervisor.h)
CAN_BE_ARMED, IS_ARMED, CAN_FLY, IS_FLYING, IS_TUMBLED, IS_LOCKED = 0, 1, 3, 4, 5, 6

# log and param element types: (TOC type byte, struct format)
LOG_TYPES = {'uint8_t': (0x01, '<B'), 'uint16_t': (0x02, '<H'), 'uint32_t': (0x03, '<L'),
             'int8_t': (0x04, '<b'), 'int16_t': (0x05, '<h'), 'int32_t': (0x06, '<i'),
             'float': (0x07, '<f'), 'FP16': (0x08, '<e')}
LOG_FORMATS = {code: fmt for code, fmt in LOG_TYPES.values()}
PARAM_TYPES = {'uint8_t': (0x08, '<B'), 'uint16_t': (0x09, '<H'), 'uint32_t': (0x0A, '<L'),
               'int8_t': (0x00, '<b'), 'int16_t': (0x01, '<h'), 'int32_t': (0x02, '<i'),
               'float': (0x06, '<f')}
PARAM_READ_ONLY = 0x40
"""Set in a param TOC entry's type byte for a read-only parameter."""

COMMANDER_WDT_STABILIZE = 0.5
"""[s] The firmware's commander watchdog: after this long without a setpoint it levels the
attitude (COMMANDER_WDT_TIMEOUT_STABILIZE)."""
COMMANDER_WDT_SHUTDOWN = 2.0
"""[s] ... and after this long it stops the motors (COMMANDER_WDT_TIMEOUT_SHUTDOWN)."""


def header(port: int, channel: int) -> int:
    """The header byte of a packet to ``port`` on ``channel`` (the two link bits set, as
    cflib and the firmware set them)."""
    return ((port & 0x0F) << 4) | (3 << 2) | (channel & 0x03)


def port_channel(head: int) -> tuple[int, int]:
    """(port, channel) of a header byte."""
    return (head >> 4) & 0x0F, head & 0x03


def packet(port: int, channel: int, data: bytes) -> bytes:
    """One CRTP packet as a UDP datagram; ValueError past :data:`MAX_DATA` bytes."""
    if len(data) > MAX_DATA:
        raise ValueError(f'CRTP data of {len(data)} bytes (at most {MAX_DATA})')
    return bytes((header(port, channel),)) + data


def toc_entry(ident: int, kind: int, group: str, name: str) -> bytes:
    """The data of a TOC V2 item reply: command, 16-bit id, the type byte, then
    ``group\\0name\\0`` (ISO-8859-1)."""
    text = group.encode('latin-1') + b'\0' + name.encode('latin-1') + b'\0'
    return struct.pack('<BHB', TOC_ITEM_V2, ident, kind) + text


def quat_compress(q: tuple[float, float, float, float]) -> int:
    """The firmware's 32-bit quaternion (x, y, z, w) of ``stateEstimateZ.quat``
    (quatcompress.h): the index of the largest component in the top two bits, then the
    other three, each a sign bit and 9 bits of magnitude over 1/sqrt(2), with the sign
    chosen so that the largest is positive."""
    largest = max(range(4), key=lambda i: abs(q[i]))
    negate = q[largest] < 0.0
    comp = largest
    for i in range(4):
        if i != largest:
            negbit = (q[i] < 0.0) ^ negate
            mag = int(((1 << 9) - 1) * (abs(q[i]) / math.sqrt(0.5)) + 0.5)
            comp = (comp << 10) | (int(negbit) << 9) | min(mag, (1 << 9) - 1)
    return comp & 0xFFFFFFFF


def quat_decompress(comp: int) -> tuple[float, float, float, float]:
    """The quaternion (x, y, z, w) of :func:`quat_compress`'s 32 bits (quatdecompress)."""
    mask = (1 << 9) - 1
    largest = comp >> 30
    q = [0.0, 0.0, 0.0, 0.0]
    squares = 0.0
    for i in (3, 2, 1, 0):
        if i != largest:
            mag, negbit = comp & mask, (comp >> 9) & 1
            comp >>= 10
            q[i] = math.sqrt(0.5) * mag / mask * (-1.0 if negbit else 1.0)
            squares += q[i] * q[i]
    q[largest] = math.sqrt(max(0.0, 1.0 - squares))
    return q[0], q[1], q[2], q[3]
