"""MCAP logs of the ROS graph (the ``ros2`` profile: CDR messages, ``ros2msg`` schemas).

Foxglove, PlotJuggler and ``ros2 bag`` (with the mcap storage plugin) open these files.
The recorder writes the serialized messages as they came off the wire; the schemas are the
message definitions of the installed interface packages, flattened with their dependencies
the way rosbag2 writes them. Reading back uses the same fast codecs as the nodes.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import Writer

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
              'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
SEPARATOR = '=' * 80


def _share_dirs(package: str) -> list[Path]:
    dirs = []
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory(package)))
    except (ImportError, LookupError, ValueError, OSError):
        pass
    dirs.append(Path(sys.prefix) / 'share' / package)
    return dirs


def _msg_text(type_name: str) -> str:
    package, _, name = type_name.replace('/msg/', '/').partition('/')
    for share in _share_dirs(package):
        path = share / 'msg' / f'{name}.msg'
        if path.exists():
            return path.read_text()
    raise FileNotFoundError(f'message definition {type_name} not found (looked in '
                            f'{[str(s) for s in _share_dirs(package)]})')


def _field_types(text: str, package: str) -> list[str]:
    """Complex field types of a .msg text, as 'pkg/Type'."""
    out = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line or '=' in line.split()[0] or len(line.split()) < 2:
            continue
        base = re.sub(r'(\[.*\]|<=\d+)$', '', line.split()[0])
        base = re.sub(r'<=\d+', '', base)
        if base in PRIMITIVES:
            continue
        if '=' in line and len(line.split()) >= 2 and line.split()[1].find('=') >= 0:
            continue                                   # a constant
        out.append(base if '/' in base else f'{package}/{base}')
    return out


def message_definition(type_name: str) -> str:
    """Flattened definition of e.g. 'nav_msgs/msg/Odometry' with every dependency."""
    root = type_name.replace('/msg/', '/')
    text = _msg_text(root)
    seen, order, stack = {root}, [], list(_field_types(text, root.split('/')[0]))
    while stack:
        dep = stack.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_text = _msg_text(dep)
        order.append((dep, dep_text))
        stack.extend(_field_types(dep_text, dep.split('/')[0]))
    parts = [text.rstrip('\n')]
    for dep, dep_text in order:
        parts.append(f'{SEPARATOR}\nMSG: {dep}\n{dep_text.rstrip(chr(10))}')
    return '\n'.join(parts) + '\n'


class McapLog:
    """Writes serialized ROS 2 messages to an MCAP file."""

    def __init__(self, stream: BinaryIO) -> None:
        self.writer = Writer(stream)
        self.writer.start(profile='ros2', library='derg_ros')
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.count = 0

    def channel(self, topic: str, type_name: str) -> int:
        """Channel id of a topic (its schema registered once)."""
        if topic not in self.channels:
            if type_name not in self.schemas:
                self.schemas[type_name] = self.writer.register_schema(
                    name=type_name, encoding='ros2msg',
                    data=message_definition(type_name).encode())
            self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=self.schemas[type_name])
        return self.channels[topic]

    def write(self, channel: int, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        """Add one serialized message."""
        self.writer.add_message(channel, log_time_ns, data,
                                log_time_ns if publish_time_ns is None else publish_time_ns,
                                self.count)
        self.count += 1

    def close(self) -> None:
        """Write the summary and index sections."""
        self.writer.finish()


def message_class(type_name: str) -> Any:
    """The rclpy message class of 'pkg/msg/Type'."""
    package, _, name = type_name.replace('/msg/', '/').partition('/')
    module = __import__(f'{package}.msg', fromlist=[name])
    return getattr(module, name)
