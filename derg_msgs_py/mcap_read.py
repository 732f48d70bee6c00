"""Reading the MCAP logs the recorder writes (:mod:`derg_msgs_py.mcap_log`): every message in
order (:func:`read_log`), or each chunk's messages batched per topic straight from the
records, in bounded memory (:func:`read_log_batches`); and a log cut short by a kill, checked
and recovered (:func:`recover_log`)."""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import Writer


def read_log(path: str | Path) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, schema name, log time [ns], serialized data) of every message, in log order.

    A log whose writer was killed before it finished (no summary section) is read record by
    record up to where it stops, in write order.
    """
    with open(path, 'rb') as stream:
        try:
            reader = make_reader(stream)
            reader.get_summary()
            complete = True
        except McapError:
            complete = False
        if complete:
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                yield (channel.topic, schema.name if schema else '', message.log_time,
                       message.data)
            return
        stream.seek(0)
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, int]] = {}
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, record.schema_id)
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, schema_id = channels[record.channel_id]
                    yield topic, schemas.get(schema_id, ''), record.log_time, record.data
        except (McapError, EOFError, ValueError):
            return


_SCHEMA, _CHANNEL, _MESSAGE_OP, _CHUNK_OP = 0x03, 0x04, 0x05, 0x06
"""The MCAP opcodes of the records this reader walks."""


_RECORD = struct.Struct('<BQ')
"""An MCAP record's opcode and length."""


_MESSAGE = struct.Struct('<HIQQ')
"""An MCAP Message record's channel id, sequence, log time and publish time; the data
follow."""


_CHUNK = struct.Struct('<QQQII')
"""An MCAP Chunk record's start and end time, uncompressed size and CRC, and the length of
its compression's name (then the name, the records' length and the records)."""


_MAGIC = 8
"""Bytes of MCAP's magic at the start of a file."""


def read_log_batches(path: str | Path) -> Iterator[dict[str, tuple[list[int], list[bytes]]]]:
    """Every message of an MCAP log, a chunk at a time, in the order the recorder wrote
    them (its receive order): per topic, the log times [ns] and serialized data of the
    chunk's messages. The index records are skipped; the mcap package parses the schema
    and channel records and decompresses each chunk, and the records' framing and the
    Message records are walked here with :mod:`struct` (MCAP's layouts: opcode and length;
    a chunk's times, sizes and compression; a message's channel id, sequence, log and
    publish time, then its data), several times faster than the package's own per-record
    parsing, for :func:`~derg_ros.tools.log_summary.result_from_log`
    (benchmarks/bench_summary.py). A log cut short is read up to where it stops."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}

    def named(op: int, data: bytes, body: int, end: int) -> None:
        parsed = (Schema if op == _SCHEMA else Channel).read(
            ReadDataStream(io.BytesIO(data[body:end])))
        if op == _SCHEMA:
            schemas[parsed.id] = parsed.name
        else:
            channels[parsed.id] = (parsed.topic, parsed.schema_id)

    def messages(data: bytes, pos: int, end: int) -> dict[str, tuple[list[int], list[bytes]]]:
        """The message records of ``data[pos:end]`` (a chunk's records, or one top-level
        message), by topic."""
        head, message = _RECORD.unpack_from, _MESSAGE.unpack_from
        header, fields = _RECORD.size, _MESSAGE.size
        by_channel: dict[int, tuple[list[int], list[bytes]]] = {}
        while pos + header <= end:
            op, size = head(data, pos)
            body = pos + header
            pos = body + size
            if pos > end:
                break
            if op == _MESSAGE_OP:
                channel, _, log_time, _ = message(data, body)
                entry = by_channel.get(channel)
                if entry is None:
                    entry = by_channel[channel] = ([], [])
                entry[0].append(log_time)
                entry[1].append(data[body + fields:pos])
            elif op in (_SCHEMA, _CHANNEL):
                named(op, data, body, pos)
        return {channels[c][0]: entry for c, entry in by_channel.items() if c in channels}

    with open(path, 'rb') as f:
        try:
            f.seek(_MAGIC)
            while True:                        # one top-level record at a time
                head = f.read(_RECORD.size)
                if len(head) < _RECORD.size:
                    return
                op, size = _RECORD.unpack(head)
                if op not in (_MESSAGE_OP, _SCHEMA, _CHANNEL, _CHUNK_OP):
                    f.seek(size, io.SEEK_CUR)  # indexes, statistics, the footer: not needed
                    continue
                body = f.read(size)
                if len(body) < size:           # cut short: the rest is lost
                    return
                if op in (_SCHEMA, _CHANNEL):
                    named(op, body, 0, size)
                elif op == _MESSAGE_OP:
                    yield messages(head + body, 0, _RECORD.size + size)
                else:
                    start, stop, size_out, crc, name_length = _CHUNK.unpack_from(body, 0)
                    at = _CHUNK.size
                    compression = body[at:at + name_length].decode()
                    at += name_length
                    (length,) = struct.unpack_from('<Q', body, at)
                    chunk = Chunk(compression=compression, data=body[at + 8:at + 8 + length],
                                  message_start_time=start, message_end_time=stop,
                                  uncompressed_crc=crc, uncompressed_size=size_out)
                    stream, inner = get_chunk_data_stream(chunk)
                    yield messages(stream.read(inner), 0, inner)
        except (McapError, EOFError, ValueError, struct.error):
            return


def log_is_complete(path: str | Path) -> bool:
    """True when the MCAP log has its summary (its writer finished)."""
    with open(path, 'rb') as stream:
        try:
            make_reader(stream).get_summary()
        except McapError:
            return False
    return True


def recover_log(path: str | Path) -> int:
    """Give a log whose writer was killed (no summary or footer) its end again: every
    record that can still be read is written, in order, into a complete MCAP file at
    ``path``. The cut original is kept beside it as ``<name>.cut``. Returns the number of
    messages recovered (0 and nothing changed for a complete log)."""
    path = Path(path)
    if log_is_complete(path):
        return 0
    cut = path.with_name(path.name + '.cut')
    path.replace(cut)
    schemas: dict[int, Schema] = {}
    count = 0
    with open(cut, 'rb') as src, open(path, 'wb') as dst:
        writer = Writer(dst)
        writer.start(profile='ros2', library='derg_ros (recovered)')
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        try:
            for record in StreamReader(src, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                    schema_ids[record.id] = writer.register_schema(
                        name=record.name, encoding=record.encoding, data=record.data)
                elif isinstance(record, Channel):
                    channel_ids[record.id] = writer.register_channel(
                        topic=record.topic, message_encoding=record.message_encoding,
                        schema_id=schema_ids.get(record.schema_id, 0),
                        metadata=dict(record.metadata))
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    writer.add_message(channel_ids[record.channel_id], record.log_time,
                                       record.data, record.publish_time, record.sequence)
                    count += 1
        except (McapError, EOFError, ValueError):
            pass                                    # the cut: everything before it is kept
        writer.finish()
    return count


BAG_METADATA = 'metadata.yaml'
"""rosbag2's description of a bag folder, beside its storage files."""


BAG_METADATA_VERSION = 8
"""rosbag2's metadata version written (8: Jazzy's fields; readers of 5-9 accept it)."""


def write_bag_metadata(path: str | Path, *, ros_distro: str = 'jazzy') -> Path:
    """Write rosbag2's ``metadata.yaml`` beside the MCAP log ``path``, so that its folder is
    a bag (``ros2 bag info``/``play`` with the mcap plugin, rosbags' reader). The counts and
    times come from the log's summary, or, for a log whose writer was killed, from reading
    it through (:func:`read_log`). Written whole, then renamed into place; returns it."""
    import yaml

    path = Path(path)
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    start, end = None, None
    summary = None
    with open(path, 'rb') as stream:
        try:
            summary = make_reader(stream).get_summary()
        except McapError:
            summary = None
        if summary is not None and summary.statistics is not None:
            stats = summary.statistics
            for cid, channel in summary.channels.items():
                schema = summary.schemas.get(channel.schema_id)
                types[channel.topic] = schema.name if schema else ''
                counts[channel.topic] = counts.get(channel.topic, 0) + \
                    stats.channel_message_counts.get(cid, 0)
            if stats.message_count:
                start, end = stats.message_start_time, stats.message_end_time
    if summary is None or summary.statistics is None:
        for topic, type_name, log_time, _ in read_log(path):
            types.setdefault(topic, type_name)
            counts[topic] = counts.get(topic, 0) + 1
            start = log_time if start is None else min(start, log_time)
            end = log_time if end is None else max(end, log_time)
    total = sum(counts.values())
    start, duration = (start or 0), ((end - start) if end is not None else 0)
    info = {
        'version': BAG_METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total,
        'topics_with_message_count': [
            {'topic_metadata': {'name': topic, 'type': types[topic],
                                'serialization_format': 'cdr', 'offered_qos_profiles': '',
                                'type_description_hash': ''},
             'message_count': counts[topic]}
            for topic in sorted(counts)],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [path.name],
        'files': [{'path': path.name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': total}],
        'custom_data': {},
        'ros_distro': ros_distro,
    }
    target = path.parent / BAG_METADATA
    tmp = target.with_suffix('.yaml.tmp')
    tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
    tmp.replace(target)
    return target
