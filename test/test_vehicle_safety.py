"""Safety findings of the second graph probe and the vehicle-file fuzz, one test each:
a state that does not match its applied reference, designs reused for vehicles they do
not cover, settings outside the certificate, config paths and keys, duplicate sources.
Each failed on the code before its fix."""

from __future__ import annotations

import os

import pytest
from conftest import ROOT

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


# --- settings outside the certificate are named at load --------------------------------
def test_settings_outside_the_certificate_are_named_in_one_warning_line(tmp_path, capsys):
    from dataclasses import replace

    from derg_ros.cli import main as derg_sim
    from derg_ros.config import ErgParams, FilterParams
    from derg_ros.governor_constants import certificate_exceptions, certificate_warning
    assert certificate_exceptions(erg=ErgParams()) == []
    assert certificate_warning('x', erg=ErgParams()) is None
    found = certificate_exceptions(erg=replace(ErgParams(), yaw_erg=False, attitude_set=None),
                                   reference_filter=FilterParams(name='bvc'),
                                   governor_on=False)
    assert len(found) == 4 and 'erg.yaw_erg false' in found[2]
    scenario = ROOT / 'config' / 'scenarios' / 'fig8.yaml'
    assert derg_sim([str(scenario), '--out', str(tmp_path / 'a'), '--no-plots']) == 0
    assert 'outside the certificate' not in capsys.readouterr().err
    assert derg_sim([str(scenario), '--out', str(tmp_path / 'b'), '--no-plots',
                     '--no-yaw-erg']) == 0
    lines = [ln for ln in capsys.readouterr().err.splitlines() if 'certificate' in ln]
    assert len(lines) == 1 and 'erg.yaw_erg false' in lines[0]
