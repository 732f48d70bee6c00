"""One virtual Crazyflie's firmware as cflib hears it over the radio
(:class:`VirtualFirmware`): the link service, the platform's protocol version, the memory
count, the log and param TOCs, log blocks, parameter reads and writes, the commander's
setpoints, the supervisor, external poses; and its state as a firmware logs it. The
fleet that flies it and serves it on UDP is :mod:`derg_ros.crazyflie.virtual`.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from derg_ros.core.control import Controller
from derg_ros.core.params import ControlGains, VehicleParams
from derg_ros.crazyflie import crtp
from derg_ros.crazyflie.onboard import (
    PSC_PARAMS,
    STATE_LOG,
    STATUS_LOG,
    log_values,
    psc_parameters,
)

FIRMWARE_PARAMS = (('commander.enHighLevel', 'uint8_t', 0), ('stabilizer.estimator',
                                                             'uint8_t', 2),
                   ('stabilizer.controller', 'uint8_t', 1))
"""Firmware parameters a ``crazyflies.yaml`` commonly writes (kept, not used)."""
PM_LOW = 3.2
"""[V] Below it the power manager's state is 3 (low power)."""


@dataclass
class LogBlock:
    """One log block the client created: its variables (TOC ids, fetch types) and period."""

    variables: list[tuple[int, int]] = field(default_factory=list)
    period: float = 0.0
    """[s] 0: not started."""
    due: float = 0.0
    """[s; the drone's clock] Its next packet."""
    layout: tuple | None = None
    """Its packing, made at its first packet (:meth:`VirtualFirmware._layout`)."""


class VirtualFirmware:
    """One Crazyflie's firmware as cflib hears it (:meth:`answer`) and what it logs
    (:meth:`log_packets`); the fleet does its physics with :attr:`setpoint`,
    :attr:`motors_on` and :attr:`controller`."""

    def __init__(self, *, name: str, vehicle: VehicleParams, gains: ControlGains,
                 battery: float, drain: float) -> None:
        self.name = name
        self.vehicle, self.gains = vehicle, gains
        self.params: dict[str, tuple[str, float]] = {
            key: ('float', value) for key, value in psc_parameters(vehicle, gains).items()}
        self.params.update({key: (kind, float(v)) for key, kind, v in FIRMWARE_PARAMS})
        self.param_names = list(self.params)
        self.log_names = [name for name, _ in STATE_LOG + STATUS_LOG]
        self.log_kinds = dict(STATE_LOG + STATUS_LOG)
        self.controller = Controller(vehicle, gains)
        """The on-board PSC, of the ``dergPsc`` values (rebuilt when one is written)."""
        self.blocks: dict[int, LogBlock] = {}
        self.armed = self.locked = self.motors_on = False
        self.setpoint: np.ndarray | None = None
        """The last position setpoint (x, y, z [m], yaw [rad]; world)."""
        self.setpoint_at = -math.inf
        """[s; the drone's clock] When it came."""
        self.battery, self.drain = battery, drain
        self.flight_time = 0.0
        self.ext_poses = 0
        """External poses received (not used: the virtual drone has no estimator)."""
        self.x = np.zeros(12)

    # ---------------------------------------------------------------- the radio's side
    def answer(self, data: bytes, now: float) -> list[bytes]:
        """The replies to one datagram received at ``now`` [s]."""
        if not data:
            return []
        if data[0] == crtp.NULL_HEADER:
            return [bytes((crtp.NULL_HEADER,))]
        port, channel = crtp.port_channel(data[0])
        body = data[1:]
        handler = self._handlers().get(port)
        return [] if handler is None or not body and port != crtp.LINKCTRL else handler(
            channel, body, now)

    def _handlers(self) -> dict[int, Callable[[int, bytes, float], list[bytes]]]:
        return {crtp.LINKCTRL: self._link, crtp.PLATFORM: self._platform,
                crtp.MEM: self._mem, crtp.LOGGING: self._log, crtp.PARAM: self._param,
                crtp.COMMANDER_GENERIC: self._generic, crtp.COMMANDER: self._legacy,
                crtp.SUPERVISOR: self._supervisor, crtp.LOCALIZATION: self._localization}

    def _link(self, channel: int, body: bytes, now: float) -> list[bytes]:
        if channel == crtp.LINK_ECHO:
            return [crtp.packet(crtp.LINKCTRL, crtp.LINK_ECHO, body)]
        if channel == crtp.LINK_SOURCE:
            return [crtp.packet(crtp.LINKCTRL, crtp.LINK_SOURCE, crtp.LINK_MAGIC)]
        return []

    def _platform(self, channel: int, body: bytes, now: float) -> list[bytes]:
        if channel == crtp.VERSION_COMMAND and body[0] == crtp.VERSION_GET_PROTOCOL:
            return [crtp.packet(crtp.PLATFORM, crtp.VERSION_COMMAND,
                                bytes((crtp.VERSION_GET_PROTOCOL, crtp.PROTOCOL_VERSION)))]
        return []

    def _mem(self, channel: int, body: bytes, now: float) -> list[bytes]:
        if channel == crtp.MEM_INFO and body[0] == crtp.MEM_INFO_COUNT:
            return [crtp.packet(crtp.MEM, crtp.MEM_INFO, bytes((crtp.MEM_INFO_COUNT, 0)))]
        return []

    def _toc(self, port: int, body: bytes, names: list[str], kind: Callable[[str], int]
             ) -> list[bytes]:
        """A TOC V2 request on ``port``: the count and CRC, or one element."""
        if body[0] == crtp.TOC_INFO_V2:
            crc = zlib.crc32(repr([(n, kind(n)) for n in names]).encode())
            return [crtp.packet(port, crtp.TOC_CHANNEL, struct.pack(
                '<BHI', crtp.TOC_INFO_V2, len(names), crc) + bytes((16, 0)))]
        if body[0] == crtp.TOC_ITEM_V2 and len(body) >= 3:
            ident = body[1] | body[2] << 8
            if ident < len(names):
                group, name = names[ident].split('.')
                return [crtp.packet(port, crtp.TOC_CHANNEL,
                                    crtp.toc_entry(ident, kind(names[ident]), group, name))]
        return []

    def _log(self, channel: int, body: bytes, now: float) -> list[bytes]:
        if channel == crtp.TOC_CHANNEL:
            return self._toc(crtp.LOGGING, body, self.log_names,
                             lambda n: crtp.LOG_TYPES[self.log_kinds[n]][0])
        if channel != crtp.LOG_SETTINGS:
            return []
        cmd = body[0]
        if cmd == crtp.LOG_RESET:
            self.blocks.clear()
            return [crtp.packet(crtp.LOGGING, crtp.LOG_SETTINGS, bytes((cmd, 0, 0)))]
        ident = body[1]
        status = 0
        if cmd in (crtp.LOG_CREATE_V2, crtp.LOG_APPEND_V2):
            if cmd == crtp.LOG_CREATE_V2:
                if ident in self.blocks:
                    status = 17                                         # EEXIST
                else:
                    self.blocks[ident] = LogBlock()
            block = self.blocks.get(ident)
            if block is None:
                status = 2                                              # ENOENT
            elif status == 0:
                spec = body[2:]
                for k in range(0, len(spec) - 2, 3):
                    var = spec[k + 1] | spec[k + 2] << 8
                    if var >= len(self.log_names):
                        status = 2
                        break
                    block.variables.append((var, spec[k] & 0x0F))
        elif cmd == crtp.LOG_START:
            block = self.blocks.get(ident)
            if block is None:
                status = 2
            else:
                block.period, block.due = max(body[2], 1) * 0.01, now
        elif cmd == crtp.LOG_STOP:
            if ident in self.blocks:
                self.blocks[ident].period = 0.0
            else:
                status = 2
        elif cmd == crtp.LOG_DELETE:
            status = 0 if self.blocks.pop(ident, None) is not None else 2
        return [crtp.packet(crtp.LOGGING, crtp.LOG_SETTINGS, bytes((cmd, ident, status)))]

    def _param(self, channel: int, body: bytes, now: float) -> list[bytes]:
        if channel == crtp.TOC_CHANNEL:
            return self._toc(crtp.PARAM, body, self.param_names,
                             lambda n: crtp.PARAM_TYPES[self.params[n][0]][0])
        if len(body) < 2:
            return []
        ident = body[0] | body[1] << 8
        if ident >= len(self.param_names):
            return []
        key = self.param_names[ident]
        kind, value = self.params[key]
        fmt = crtp.PARAM_TYPES[kind][1]
        if channel == crtp.PARAM_READ:
            return [crtp.packet(crtp.PARAM, crtp.PARAM_READ,
                                body[:2] + b'\0' + struct.pack(fmt, _cast(kind, value)))]
        if channel == crtp.PARAM_WRITE and len(body) >= 2 + struct.calcsize(fmt):
            (new,) = struct.unpack(fmt, body[2:2 + struct.calcsize(fmt)])
            self.params[key] = (kind, float(new))
            if key in PSC_PARAMS:
                self._rebuild_controller()
            return [crtp.packet(crtp.PARAM, crtp.PARAM_WRITE, body[:2] + struct.pack(
                fmt, _cast(kind, self.params[key][1])))]
        return []

    def _rebuild_controller(self) -> None:
        """The on-board PSC of the ``dergPsc`` values now held."""
        v = {k: self.params[k][1] for k in PSC_PARAMS}
        p = [v[k] for k in PSC_PARAMS]
        gains = ControlGains(k_p=p[0], k_d=p[1], k_r=np.array(p[2:5]), k_omega=np.array(p[5:8]))
        model = dataclasses.replace(self.vehicle, mass=p[8], thrust_constant=p[9])
        self.controller = Controller(model, gains)

    def _generic(self, channel: int, body: bytes, now: float) -> list[bytes]:
        if channel != crtp.SETPOINT_CHANNEL:
            return []
        if body[0] == crtp.TYPE_STOP:
            self.motors_on = False
            self.setpoint = None
        elif body[0] == crtp.TYPE_POSITION and len(body) >= 17:
            x, y, z, yaw = struct.unpack('<ffff', body[1:17])
            if all(math.isfinite(c) for c in (x, y, z, yaw)) and self.armed and not self.locked:
                self.setpoint = np.array([x, y, z, math.radians(yaw)])
                self.setpoint_at = now
                self.motors_on = True
        return []

    def _legacy(self, channel: int, body: bytes, now: float) -> list[bytes]:
        if len(body) >= 14 and struct.unpack('<fffH', body[:14])[3] == 0:
            self.motors_on = False                 # cflib's close_link sends thrust 0
            self.setpoint = None
        return []

    def _supervisor(self, channel: int, body: bytes, now: float) -> list[bytes]:
        cmd = body[0]
        if channel == crtp.SUPERVISOR_INFO and cmd == crtp.GET_STATE_BITFIELD:
            return [crtp.packet(crtp.SUPERVISOR, crtp.SUPERVISOR_INFO, bytes(
                (cmd | crtp.RESPONSE,)) + struct.pack('<H', self.supervisor_bits()))]
        if channel != crtp.SUPERVISOR_COMMAND:
            return []
        if cmd == crtp.ARM_SYSTEM and len(body) >= 2:
            ok = not self.locked
            if ok:
                self.armed = bool(body[1])
                if not self.armed:
                    self.motors_on, self.setpoint = False, None
            return [crtp.packet(crtp.SUPERVISOR, crtp.SUPERVISOR_COMMAND, bytes(
                (cmd | crtp.RESPONSE, int(ok), int(self.armed))))]
        if cmd == crtp.EMERGENCY_STOP:
            self.locked, self.armed, self.motors_on, self.setpoint = True, False, False, None
        return []

    def _localization(self, channel: int, body: bytes, now: float) -> list[bytes]:
        self.ext_poses += 1
        return []

    # ---------------------------------------------------------------- state and logs
    def supervisor_bits(self) -> int:
        """``supervisor.info``: can be armed, is armed, can fly, is flying, is locked."""
        flying = self.motors_on and self.x[2] > 0.02
        bits = [(crtp.CAN_BE_ARMED, not self.locked), (crtp.IS_ARMED, self.armed),
                (crtp.CAN_FLY, self.armed and not self.locked), (crtp.IS_FLYING, flying),
                (crtp.IS_LOCKED, self.locked)]
        return sum(1 << bit for bit, on in bits if on)

    def vbat(self) -> float:
        """[V] The battery's voltage now."""
        return self.battery - self.drain * self.flight_time

    def values(self) -> dict[str, float]:
        """Every log variable's value now."""
        out = log_values(self.x)
        vbat = self.vbat()
        out.update({'pm.vbat': vbat, 'pm.state': 3 if vbat < PM_LOW else 0,
                    'supervisor.info': self.supervisor_bits()})
        return out

    def log_packets(self, now: float) -> list[bytes]:
        """The log packets due at ``now`` [s] (timestamp: ms since start, 3 bytes)."""
        out, values = [], None
        for ident, block in self.blocks.items():
            if block.period <= 0.0 or now < block.due:
                continue
            block.due += block.period * max(1, math.floor((now - block.due) / block.period)
                                            + 1)
            values = values or self.values()
            if block.layout is None or block.layout[2] != len(block.variables):
                block.layout = self._layout(block)
            packer, names, _, ints = block.layout
            data = (bytes((ident,)) + (int(now * 1000) & 0xFFFFFF).to_bytes(3, 'little')
                    + packer.pack(*[int(round(values[n])) if i else float(values[n])
                                    for n, i in zip(names, ints)]))
            if len(data) <= crtp.MAX_DATA:
                out.append(crtp.packet(crtp.LOGGING, crtp.LOG_DATA, data))
        return out

    def _layout(self, block: LogBlock) -> tuple:
        """A block's packing: (its struct, variable names, count, which are integers)."""
        fmt = '<' + ''.join(crtp.LOG_FORMATS[f][1:] for _, f in block.variables)
        names = [self.log_names[v] for v, _ in block.variables]
        ints = [_log_kind(f) not in ('float', 'FP16') for _, f in block.variables]
        return struct.Struct(fmt), names, len(block.variables), ints

    def watchdog(self, now: float) -> None:
        """The commander watchdog: motors off :data:`~crtp.COMMANDER_WDT_SHUTDOWN` after the
        last setpoint."""
        if self.motors_on and now - self.setpoint_at > crtp.COMMANDER_WDT_SHUTDOWN:
            self.motors_on, self.setpoint = False, None


def _log_kind(code: int) -> str:
    return next(k for k, (c, _) in crtp.LOG_TYPES.items() if c == code)


def _cast(kind: str, value: float) -> float | int:
    """``value`` as the struct of a C type wants it."""
    return float(value) if kind in ('float', 'FP16') else int(round(value))
