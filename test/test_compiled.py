"""The compile decorator: a read-only install compiles in memory and says so once, and the
census of compiled signatures that tells a compilation in flight."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
from numba.core.caching import CacheImpl

from derg_ros.core import compiled

pytestmark = pytest.mark.unit


def test_without_a_cache_folder_kernels_compile_in_memory_said_once(monkeypatch, capsys):
    monkeypatch.setattr(CacheImpl, '_locator_classes', [])      # no folder is writable
    monkeypatch.setattr(compiled, '_in_memory', [])

    def twice(x):
        return 2.0 * x

    def thrice(x):
        return 3.0 * x

    f, g = compiled.kernel(twice), compiled.kernel(thrice)
    assert f(1.5) == 3.0 and g(1.0) == 3.0
    assert capsys.readouterr().err.count(compiled.IN_MEMORY_WARNING) == 1


def test_the_census_counts_each_new_signature(monkeypatch):
    probe = types.ModuleType('derg_ros._census_probe')

    def halve(x):
        return 0.5 * x

    probe.halve = compiled.kernel(halve)
    monkeypatch.setitem(sys.modules, probe.__name__, probe)
    assert compiled.compiled_signatures()['derg_ros._census_probe.halve'] == 0
    probe.halve(1.0)
    probe.halve(2.0)                                      # the same signature again
    assert compiled.compiled_signatures()['derg_ros._census_probe.halve'] == 1
    probe.halve(np.ones(2))                               # a new one
    assert compiled.compiled_signatures()['derg_ros._census_probe.halve'] == 2


def test_rows_are_always_writable():
    buffer = np.frombuffer(np.arange(6.0).tobytes())            # a message's buffer
    out = compiled.rows(buffer.reshape(2, 3), (2,), 3)
    assert out.flags.writeable and out.flags.c_contiguous
    np.testing.assert_array_equal(out, np.arange(6.0).reshape(2, 3))


def test_an_edited_source_drops_every_cached_kernel_beside_the_sources(tmp_path):
    """numba checks only the defining file of a cached function; a kernel that calls into
    an edited module must not keep running its old code."""
    from derg_ros import SOURCES_STAMP, drop_stale_numba_caches

    pkg, other = tmp_path / 'pkg', tmp_path / 'other'
    for root in (pkg, other):
        (root / '__pycache__').mkdir(parents=True)
        (root / 'mod.py').write_text('x = 1\n')
    cached = [pkg / '__pycache__' / 'mod.f-3.py312.nbi', other / '__pycache__' / 'a.nbc']
    for path in cached:
        path.write_bytes(b'old')
    assert drop_stale_numba_caches([pkg, other]) == 2          # no stamp yet: dropped
    assert not any(p.exists() for p in cached)
    assert (pkg / '__pycache__' / SOURCES_STAMP).is_file()
    for path in cached:
        path.write_bytes(b'new')
    assert drop_stale_numba_caches([pkg, other]) == 0          # sources unchanged: kept
    (other / 'mod.py').write_text('x = 2\n')                    # an edit in the other tree
    assert drop_stale_numba_caches([pkg, other]) == 2
    assert not any(p.exists() for p in cached)
