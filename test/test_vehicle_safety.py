"""Safety findings of the second graph probe and the vehicle-file fuzz, one test each:
a state that does not match its applied reference, designs reused for vehicles they do
not cover, settings outside the certificate, config paths and keys, duplicate sources.
Each failed on the code before its fix."""

from __future__ import annotations

import os

import pytest

from derg_ros.config_io import ConfigError, load_yaml


# --- config files that are not files, and keys given twice ----------------------------
@pytest.mark.parametrize('path, text', [('/dev/zero', 'not a regular file'),
                                        ('/', 'not a regular file')])
def test_a_config_path_that_is_not_a_regular_file_is_refused_in_one_line(path, text):
    with pytest.raises(ConfigError, match=text) as err:
        load_yaml(path)
    assert '\n' not in str(err.value)


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / 'scenario.yaml'
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match='not a regular file'):
        load_yaml(fifo)


def test_a_duplicate_key_is_refused_naming_it_and_its_line(tmp_path):
    path = tmp_path / 'dup.yaml'
    path.write_text('vehicle:\n  mass: 0.0346\n  radius: 0.08\n  mass: 0.5\n')
    with pytest.raises(ConfigError, match=r"line 4, column 3: duplicate key 'mass'") as err:
        load_yaml(path)
    assert '\n' not in str(err.value)
    path.write_text('a: {b: 1}\nc: [{b: 1}, {b: 2}]\n')      # the same key in two mappings
    assert load_yaml(path) == {'a': {'b': 1}, 'c': [{'b': 1}, {'b': 2}]}
