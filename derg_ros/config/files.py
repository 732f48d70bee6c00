"""Reading configuration files: the package's config directory, bounded YAML loading and the
files' version. A file that cannot be read raises
:class:`~derg_ros.core.checks.ConfigError`, naming the file.
"""

from __future__ import annotations

import stat
import sys
from pathlib import Path

import yaml

from derg_ros.core.checks import ConfigError

PACKAGE = 'derg_ros'


def config_dir() -> Path:
    """The package's config directory: share/derg_ros/config of the ament index (a sourced
    colcon install), else of this interpreter's prefix (an install into a venv), else the
    checkout's config/."""
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory(PACKAGE)) / 'config'
        if share.is_dir():
            return share
    except (ImportError, LookupError, ValueError, OSError):
        pass
    prefix = Path(sys.prefix) / 'share' / PACKAGE / 'config'
    checkout = Path(__file__).resolve().parents[2] / 'config'   # derg_ros/config/files.py
    return prefix if prefix.is_dir() and not checkout.is_dir() else checkout


MAX_CONFIG_BYTES = 1 << 20
"""Largest configuration or scenario file read [bytes] (the shipped ones are < 10 kB)."""


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a mapping that repeats a key (plain YAML lets the last
    value win without a word; YAML 1.2 says keys must be unique)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                repeated = key in seen
            except TypeError:                  # an unhashable key: the base class says so
                break
            if repeated:
                raise yaml.constructor.ConstructorError(
                    None, None, f'duplicate key {key!r}', key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_yaml(path: str | Path) -> dict:
    """Parse a YAML file into a mapping. Refused with a one-line :class:`ConfigError`: a
    path that is not a regular file (a folder, a device such as /dev/zero, a FIFO), a
    file that cannot be read, is over :data:`MAX_CONFIG_BYTES`, is not UTF-8 text, is not
    valid YAML, or repeats a key in a mapping (the message gives the line and column)."""
    path = Path(path)
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f'{path}: not a regular file; expected a YAML file')
        size = info.st_size
        if size > MAX_CONFIG_BYTES:
            raise ConfigError(f'{path}: {size} bytes is too large for a configuration file '
                              f'(at most {MAX_CONFIG_BYTES})')
        with path.open('rb') as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)   # bounded, whatever the size said
        if len(raw) > MAX_CONFIG_BYTES:
            raise ConfigError(f'{path}: over {MAX_CONFIG_BYTES} bytes is too large for a '
                              'configuration file')
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read file ({exc.strerror})') from None
    try:
        if b'\0' in raw:
            raise UnicodeDecodeError('utf-8', raw, raw.index(b'\0'), raw.index(b'\0') + 1,
                                     'NUL byte')
        text = raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise ConfigError(f'{path}: not a text file (byte {exc.start} is not UTF-8 text); '
                          'expected YAML') from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ConfigError(f'{path}: not valid YAML{where}: {problem}') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a YAML mapping at top level')
    return data


FILE_VERSION = 1
"""The ``fileversion`` of the vehicle and scenario files this package reads."""


def check_file_version(data: dict, where: str) -> None:
    """Refuse a vehicle or scenario mapping whose ``fileversion`` is not
    :data:`FILE_VERSION` (a file written for another layout would otherwise be read with
    this one's meaning); a file without the key is taken as the current version."""
    version = data.get('fileversion', FILE_VERSION)
    if isinstance(version, bool) or version != FILE_VERSION:
        raise ConfigError(f'{where}: fileversion {version!r} is not supported (this derg_ros '
                          f'reads fileversion {FILE_VERSION})')


def resolve_config(path: str) -> Path:
    """A config path as given, or relative to :func:`config_dir`."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return config_dir() / p
