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
