"""rcl's take and publish called from compiled code: derg_agent's tick takes its odometry,
runs the fused step and publishes p^v in one compiled call, with no Python between them
(:func:`~derg_ros.nodes.fused_kernels.direct_agent_tick`).

rclpy's ``take_message`` and ``publish`` are C calls too, but each goes through
pybind11, a handle's context manager, a new ``bytes`` object and a dict of message info:
at 500 Hz in a process among a dozen on two cores, each tick starts with cold caches and
that Python is most of it (docs/compiled_kernel.md). Here the compiled tick calls rcl's
``rcl_take_serialized_message``, ``rcl_publish_serialized_message``, libc's ``memmove``
and ``clock_gettime`` by address (:func:`c_call3`, :func:`c_call4`; the addresses are
arguments, so numba caches the kernel), on the same rcl subscription and publishers that
the node created through rclpy (``handle.pointer``).

:class:`DirectIO` owns what those calls need: the serialized-message structs
(``rcutils_uint8_array_t``), a message-info buffer, a timespec, and the handles of the
subscription and publishers, held in use (rclpy's own guard) from :meth:`DirectIO.__init__`
to :meth:`DirectIO.close`, so that a node destroyed while a tick is still in a call never
frees what that call uses.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

RCL_RET_OK = 0
RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401
"""rcl's return codes (rcl/types.h): success, and a take that found no message."""
CLOCK_REALTIME = 0
"""clock_gettime's clock id of the system clock (what rclpy's ROS time is off sim time)."""

IO_TAKE, IO_PUBLISH, IO_COPY, IO_CLOCK = 0, 1, 2, 3
"""Slots of :attr:`DirectIO.io`: the functions' addresses..."""
IO_SUB, IO_TAKEN, IO_INFO, IO_RAW, IO_TIMESPEC, IO_PV_PUB, IO_PV_MSG, IO_RADIO_PUB = range(4, 12)
"""... and the objects': the rcl subscription, the taken message's struct, the message
info, the buffer the taken bytes are copied to, the timespec, the p^v publisher, the p^v
message's struct (its buffer: the fused tick's p^v bytes) and the radio copy's publisher."""
IO_SLOTS = 12
ARRAY_WORDS = 8
"""int64 words of an ``rcutils_uint8_array_t``: buffer, length, capacity and the allocator's
four functions and state."""
ARRAY_BUFFER, ARRAY_LENGTH = 0, 1
INFO_BYTES = 256
"""Bytes kept for an ``rmw_message_info_t`` (64 in Jazzy)."""
TAKE_CAPACITY = 1024
"""[B] The taken message's first buffer (rmw grows it when a message is larger)."""


def _codegen_call(n: int):
    """The LLVM of a call of the C function at address args[0] with n int64 arguments,
    returning its int32 (rcl_ret_t; the value of a pointer-returning function is ignored)."""
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.IntType(32), [i64] * n)
        function = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(function, list(args[1:]))
    return codegen


@intrinsic
def c_call3(typingctx: Any, address: Any, a: Any, b: Any, c: Any) -> Any:
    """``((int32 (*)(int64, int64, int64)) address)(a, b, c)`` in compiled code."""
    return types.int32(types.int64, types.int64, types.int64, types.int64), _codegen_call(3)


@intrinsic
def c_call4(typingctx: Any, address: Any, a: Any, b: Any, c: Any, d: Any) -> Any:
    """``((int32 (*)(int64, int64, int64, int64)) address)(a, b, c, d)`` in compiled code."""
    return (types.int32(types.int64, types.int64, types.int64, types.int64, types.int64),
            _codegen_call(4))


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p),
                ('state', ctypes.c_void_p)]


def _address(function: Any) -> int:
    return int(ctypes.cast(function, ctypes.c_void_p).value)


def _libraries() -> tuple[Any, Any, Any]:
    """rcl, rcutils and libc, as the process loaded them (rclpy links the first two: a
    dlopen by soname returns the loaded copy)."""
    return (ctypes.CDLL('librcl.so'), ctypes.CDLL('librcutils.so'),
            ctypes.CDLL(ctypes.util.find_library('c')))


class DirectIO:
    """What :func:`~derg_ros.nodes.fused_kernels.direct_agent_tick` takes from and
    publishes to: ``subscription`` (rclpy's, KEEP_LAST 1, raw), ``publisher`` and
    ``radio_publisher`` (rclpy's; both get the bytes of ``message``, a uint8 array that
    the fused tick rewrites in place), the taken bytes copied into :attr:`raw` (``size``
    bytes at most; a larger message is read by :meth:`taken_bytes`). ``placeholder``: no
    rcl at all, only the arrays' types (for compiling the kernel before the node is
    ready)."""

    def __init__(self, subscription: Any = None, publisher: Any = None,
                 radio_publisher: Any = None, *, message: np.ndarray, size: int,
                 placeholder: bool = False) -> None:
        self.io = np.zeros(IO_SLOTS, dtype=np.int64)
        self.taken = np.zeros(ARRAY_WORDS, dtype=np.int64)
        self.pv_message = np.zeros(ARRAY_WORDS, dtype=np.int64)
        self.info = np.zeros(INFO_BYTES, dtype=np.uint8)
        self.raw = np.zeros(size, dtype=np.uint8)
        self.timespec = np.zeros(2, dtype=np.int64)
        self.message = message
        self.handles: list[Any] = []
        self.rcutils = None
        if placeholder:
            return
        rcl, rcutils, libc = _libraries()
        self.rcutils = rcutils
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = (ctypes.c_void_p, ctypes.c_size_t,
                                                      ctypes.POINTER(_Allocator))
        rcutils.rcutils_uint8_array_fini.argtypes = (ctypes.c_void_p,)
        allocator = rcutils.rcutils_get_default_allocator()
        if rcutils.rcutils_uint8_array_init(self.taken.ctypes.data, TAKE_CAPACITY,
                                            ctypes.byref(allocator)) != 0:
            raise MemoryError('rcutils_uint8_array_init failed')
        self.pv_message[ARRAY_BUFFER] = message.ctypes.data
        self.pv_message[ARRAY_LENGTH] = self.pv_message[2] = message.size
        for handle in (subscription.handle, publisher.handle, radio_publisher.handle):
            handle.__enter__()                 # in use: rclpy defers their destruction
            self.handles.append(handle)
        io = self.io
        io[IO_TAKE] = _address(rcl.rcl_take_serialized_message)
        io[IO_PUBLISH] = _address(rcl.rcl_publish_serialized_message)
        io[IO_COPY] = _address(libc.memmove)
        io[IO_CLOCK] = _address(libc.clock_gettime)
        io[IO_SUB] = subscription.handle.pointer
        io[IO_TAKEN] = self.taken.ctypes.data
        io[IO_INFO] = self.info.ctypes.data
        io[IO_RAW] = self.raw.ctypes.data
        io[IO_TIMESPEC] = self.timespec.ctypes.data
        io[IO_PV_PUB] = publisher.handle.pointer
        io[IO_PV_MSG] = self.pv_message.ctypes.data
        io[IO_RADIO_PUB] = radio_publisher.handle.pointer

    def taken_bytes(self) -> bytes:
        """The message the last call took, whole (what the Python path is handed)."""
        return ctypes.string_at(int(self.taken[ARRAY_BUFFER]), int(self.taken[ARRAY_LENGTH]))

    def close(self) -> None:
        """Give the handles back (rclpy may destroy them now) and free the taken buffer."""
        handles, self.handles = self.handles, []
        for handle in reversed(handles):
            handle.__exit__(None, None, None)
        if self.rcutils is not None and self.taken[ARRAY_BUFFER]:
            self.rcutils.rcutils_uint8_array_fini(self.taken.ctypes.data)
            self.taken[:] = 0
        self.io[:] = 0


def rcl_failure(what: str, ret: int) -> RuntimeError:
    """The exception of an rcl call that failed (as rclpy raises on a failed publish)."""
    return RuntimeError(f'{what} failed: rcl returned {ret}')
