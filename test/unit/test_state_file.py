# Copyright 2026 rw_allocator maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The ``state_file``: runtime changes kept atomically, torn files refused.

A wheel disabled at run time came back enabled after a crash. These tests drive the pure file
logic (no ROS): a round trip, every byte offset of a torn write, a crash between the temp file
and the rename, and the whole validation with the parameter file at startup.
"""

import json
import os

import pytest
from rw_allocator.config.config import config_from_parameters
from rw_allocator.runtime.state_file import (encode_state, MAX_STATE_BYTES, read_state,
                                             StateFileError, StateLock, StateStore,
                                             write_state)

DISABLED = {'enabled': [True, True, False, True, True, True]}   #: rw3 failed
LIMITS = {'max_torque': [0.15], 'allocation_law': 'blend', 'blend_k': 0.25}


def test_a_recorded_change_survives_a_restart(tmp_path):
    path = tmp_path / 'state.json'
    store = StateStore(path)
    assert not store.existed and store.changes == {} and not path.exists()
    store.record(DISABLED)
    store.record(LIMITS)                       # merged: both kept
    again = StateStore(path)
    assert again.existed and dict(again.changes) == {**DISABLED, **LIMITS}
    cfg = again.restore({})                    # over the parameter file's values (defaults)
    assert cfg.enabled.tolist() == DISABLED['enabled'] and cfg.law == 'blend'
    assert cfg == config_from_parameters({**DISABLED, **LIMITS})
    assert 'enabled=[True, True, False, True, True, True]' in again.summary()
    assert not (tmp_path / 'state.json.tmp').exists()


def test_values_keep_their_types_through_the_file(tmp_path):
    path = tmp_path / 'state.json'
    cfg = config_from_parameters({'control_rate_hz': 50, 'symmetric.count': 4})
    changes = {k: cfg.parameters()[k] for k in ('control_rate_hz', 'symmetric.count',
                                                'wheel_names', 'max_torque', 'enabled')}
    write_state(path, changes)
    back = read_state(path)
    assert back == {k: list(v) if isinstance(v, tuple) else v for k, v in changes.items()}
    assert type(back['control_rate_hz']) is float and type(back['symmetric.count']) is int


def test_every_torn_write_is_refused_or_the_last_good_state_never_a_crash(tmp_path):
    # truncate the file at every byte offset: refused with one line, or (only when just the
    # final newline is cut) exactly the state that was written
    path = tmp_path / 'state.json'
    write_state(path, {**DISABLED, **LIMITS})
    good = path.read_bytes()
    expected = read_state(path)
    loaded = refused = 0
    for cut in range(len(good)):
        path.write_bytes(good[:cut])
        try:
            state = read_state(path)
        except StateFileError as exc:
            assert str(exc).startswith(f'{path}: ') and '\n' not in str(exc)
            refused += 1
            continue
        assert state == expected, cut
        loaded += 1
    assert refused == len(good) - 1 and loaded == 1     # only the cut newline loads


def test_a_crash_before_the_rename_leaves_the_previous_state(tmp_path):
    # kill -9 between writing the temp file and os.replace: the reader sees the old file,
    # the stray temp is ignored, and the next write replaces it
    path = tmp_path / 'state.json'
    write_state(path, DISABLED)
    (tmp_path / 'state.json.tmp').write_bytes(encode_state(LIMITS)[:17])   # half written
    assert read_state(path) == DISABLED
    store = StateStore(path)
    store.record(LIMITS)
    assert read_state(path) == {**DISABLED, **LIMITS}
    assert not (tmp_path / 'state.json.tmp').exists()


@pytest.mark.parametrize('data, match', [
    (b'', r'empty file \(a torn write\?\)'),                              # zero bytes
    (b'\xff\xfe', r'not valid JSON'),                                     # not UTF-8
    (b'[1, 2]', r'not a state file: expected the fields'),                # not a mapping
    (b'{"parameters": {}}', r'not a state file'),                         # fields missing
    (json.dumps({'format': 'rw_allocator/state_file', 'version': 2, 'parameters': {},
                 'sha256': ''}).encode(), r'version 2, this allocator reads'),   # a newer one
    (json.dumps({'format': 'rw_allocator/state_file', 'version': True, 'parameters': {},
                 'sha256': ''}).encode(), r'version True'),               # bool is not 1
    (encode_state(DISABLED).replace(b'false', b'true '), r'checksum mismatch'),  # edited
    (encode_state(DISABLED).replace(b'true', b'NaN ', 1), r'not valid JSON'),    # NaN
])
def test_an_invalid_file_is_refused_with_one_line(tmp_path, data, match):
    path = tmp_path / 'state.json'
    path.write_bytes(data)
    with pytest.raises(StateFileError, match=match):
        read_state(path)
    with pytest.raises(StateFileError, match=match):
        StateStore(path)


@pytest.mark.parametrize('params, match', [
    ({'qos.depth': 5}, r"\['qos.depth'\] are not parameters that change at run time"),
    ({'state_file': '/x'}, r"\['state_file'\] are not parameters"),       # read-only
    ({'no_such': 1}, r"\['no_such'\] are not parameters"),                # unknown
])
def test_only_run_time_parameters_may_be_kept(tmp_path, params, match):
    path = tmp_path / 'state.json'
    path.write_bytes(encode_state(params))
    with pytest.raises(StateFileError, match=match):
        read_state(path)


def test_saved_values_are_validated_whole_with_the_parameter_file(tmp_path):
    # the file now has four wheels; the state kept an enabled list of six: refused, not mixed
    path = tmp_path / 'state.json'
    write_state(path, DISABLED)
    store = StateStore(path)
    with pytest.raises(StateFileError, match=r'the saved changes do not validate with the '
                                             r'parameters: invalid configuration: enabled '
                                             r'must have 0 or 4 values'):
        store.restore({'symmetric.count': 4})
    write_state(path, {'max_torque': [-1.0]})                # a value that never validates
    with pytest.raises(StateFileError,
                       match=r'max_torque elements must be in \[1e-100, 1e\+100\]'):
        StateStore(path).restore({})


def test_a_missing_directory_is_refused_at_open(tmp_path):
    with pytest.raises(StateFileError, match=r'directory .*no_dir does not exist'):
        StateStore(tmp_path / 'no_dir' / 'state.json')


def test_an_unreadable_file_is_refused(tmp_path):
    path = tmp_path / 'state.json'
    os.mkdir(path)                                           # a directory where the file is
    with pytest.raises(StateFileError, match=r'cannot read'):
        read_state(path)


def test_a_failed_write_leaves_the_old_file_no_temp_and_says_why(tmp_path, monkeypatch):
    # an fsync error must leave no state.json.tmp behind
    path = tmp_path / 'state.json'
    store = StateStore(path)
    assert store.record(DISABLED) is None
    real_fsync = os.fsync

    def failing_fsync(fd):
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(os, 'fsync', failing_fsync)
    with pytest.raises(OSError, match='No space left'):
        write_state(path, LIMITS)
    assert not (tmp_path / 'state.json.tmp').exists() and read_state(path) == DISABLED
    assert store.record(LIMITS) == f'cannot write {path}: No space left on device'
    assert not (tmp_path / 'state.json.tmp').exists() and read_state(path) == DISABLED
    monkeypatch.setattr(os, 'fsync', real_fsync)
    assert store.record({}) is None                          # the next write carries both
    assert read_state(path) == {**DISABLED, **LIMITS}


def test_a_write_into_a_directory_that_became_a_file_says_why(tmp_path):
    folder = tmp_path / 'd'
    folder.mkdir()
    store = StateStore(folder / 'state.json')
    folder.rmdir()
    folder.write_text('')                                    # root ignores chmod: no dir
    assert store.record(DISABLED) == f'cannot write {folder / "state.json"}: Not a directory'


# ---------------------------------------------------------------------- other processes
def test_a_link_planted_at_the_temp_path_is_never_followed(tmp_path):
    victim = tmp_path / 'victim'
    victim.write_bytes(b'precious')
    path = tmp_path / 'state.json'
    os.symlink(victim, tmp_path / 'state.json.tmp')
    write_state(path, DISABLED)
    assert victim.read_bytes() == b'precious' and read_state(path) == DISABLED
    assert not os.path.lexists(tmp_path / 'state.json.tmp')


def test_a_temp_file_planted_after_the_cleanup_is_refused_not_written_through(
        tmp_path, monkeypatch):
    # the race: a link appears between the unlink of a stray temp and the create
    import rw_allocator.runtime.state_file as state_file
    victim = tmp_path / 'victim'
    victim.write_bytes(b'precious')
    path = tmp_path / 'state.json'
    store = StateStore(path)
    os.symlink(victim, tmp_path / 'state.json.tmp')
    monkeypatch.setattr(state_file, '_discard', lambda tmp: None)
    assert store.record(DISABLED) == f'cannot write {path}: File exists'
    assert victim.read_bytes() == b'precious' and not path.exists()


def test_a_link_at_the_state_path_is_refused_with_its_reason(tmp_path):
    other = tmp_path / 'other.json'
    write_state(other, DISABLED)
    path = tmp_path / 'state.json'
    os.symlink(other, path)
    with pytest.raises(StateFileError, match=r'state.json: cannot read: is a symbolic link '
                                             r'\(refused, never followed\)'):
        StateStore(path)


def test_a_fifo_at_the_state_path_is_refused_without_blocking(tmp_path):
    # opening a FIFO for reading would wait for a writer: the node would hang at configure
    path = tmp_path / 'state.json'
    os.mkfifo(path)
    with pytest.raises(StateFileError, match=r'state.json: cannot read: is not a regular file'):
        StateStore(path)
    os.mkfifo(tmp_path / 'other.json.lock')
    with pytest.raises(StateFileError, match=r'cannot open the lock .*is not a regular file'):
        StateLock(tmp_path / 'other.json')


def test_the_file_is_private_to_its_owner(tmp_path):
    path = tmp_path / 'state.json'
    write_state(path, DISABLED)
    assert path.stat().st_mode & 0o777 == 0o600


def test_a_file_of_another_node_is_refused_naming_both(tmp_path):
    path = tmp_path / 'state.json'
    StateStore(path, '/sc1/allocator_node').record(DISABLED)
    assert StateStore(path, '/sc1/allocator_node').changes == DISABLED
    with pytest.raises(StateFileError, match=r"kept by node '/sc1/allocator_node', not by "
                                             r"this node '/sc2/allocator_node'"):
        StateStore(path, '/sc2/allocator_node')
    assert json.loads(path.read_text())['node'] == '/sc1/allocator_node'


def test_a_second_holder_of_the_lock_is_refused_naming_the_first(tmp_path):
    path = tmp_path / 'state.json'
    first = StateLock(path, '/sc1/allocator_node')
    with pytest.raises(StateFileError, match=rf'state.json: in use by pid {os.getpid()} '
                                             rf'\(node \'/sc1/allocator_node\'\)'):
        StateLock(path, '/sc2/allocator_node')
    assert first.held
    first.release()
    first.release()                                          # idempotent
    second = StateLock(path, '/sc2/allocator_node')
    assert (tmp_path / 'state.json.lock').read_text() == f'{os.getpid()} /sc2/allocator_node\n'
    assert (tmp_path / 'state.json.lock').stat().st_mode & 0o777 == 0o600
    second.release()


def test_a_link_at_the_lock_path_is_refused(tmp_path):
    os.symlink(tmp_path / 'victim', tmp_path / 'state.json.lock')
    with pytest.raises(StateFileError, match=r'cannot open the lock .*is a symbolic link'):
        StateLock(tmp_path / 'state.json')
    assert not (tmp_path / 'victim').exists()


def _signed(params, node='/allocator_node'):
    """Sign a state file over whatever it holds (a forger can compute the checksum)."""
    import hashlib
    body = {'format': 'rw_allocator/state_file', 'version': 1, 'node': node,
            'parameters': params}
    text = json.dumps(body, sort_keys=True, separators=(',', ':'))
    return json.dumps(dict(body, sha256=hashlib.sha256(text.encode()).hexdigest())).encode()


@pytest.mark.parametrize('data, match', [
    (b'[' * 100000 + b']' * 100000, r'not a state file: nested too deeply'),
    (b'{"a":' * 40000 + b'1' + b'}' * 40000, r'not a state file: nested too deeply'),
    (b' ' * (MAX_STATE_BYTES + 1), rf'larger than {MAX_STATE_BYTES} bytes'),
    (b'{"parameters": {"blend_k": ' + b'9' * 5000 + b'}}', r'not valid JSON'),  # int digits
    (_signed({'enabled': [[True]] * 6}), r"\['enabled'\] must each be a value or a flat list"),
    (_signed({'enabled': [True] * 6}, node=7), r'"node" must be a node name'),
    (encode_state(DISABLED).replace(b'"node"', b'"nodes"'), r'not a state file: expected the '
                                                            r'fields'),
])
def test_malformed_content_gives_one_line_with_its_reason(tmp_path, data, match):
    path = tmp_path / 'state.json'
    path.write_bytes(data)
    with pytest.raises(StateFileError, match=match) as err:
        StateStore(path)
    assert '\n' not in str(err.value) and str(err.value).startswith(f'{path}: ')


def test_a_huge_integer_that_parses_is_refused_by_the_validation(tmp_path):
    path = tmp_path / 'state.json'
    path.write_bytes(_signed({'max_torque': [10 ** 400]}))
    with pytest.raises(StateFileError, match=r'max_torque must contain only finite numbers'):
        StateStore(path).restore({})


def test_a_hundred_thousand_names_are_refused_before_parsing(tmp_path):
    path = tmp_path / 'state.json'
    path.write_bytes(encode_state({'wheel_names': [f'w{k}' for k in range(100000)]}))
    with pytest.raises(StateFileError, match=r'larger than'):
        StateStore(path)


@pytest.mark.parametrize('lock, saved, match', [
    ('tighten_only', {'max_torque': [100.0]}, r'the saved changes loosen the parameters: '
                                              r'refused by lock tighten_only: max_torque 100 '
                                              r'above its start-up value 0.2'),
    ('tighten_only', {'enabled': [True] * 6}, r"enabled would enable \['rw6'\]"),
    ('frozen', {'allocation_law': 'l2'}, r'refused by lock frozen: allocation_law cannot '
                                         r'change'),
])
def test_under_a_lock_a_forged_file_that_loosens_is_refused(tmp_path, lock, saved, match):
    path = tmp_path / 'state.json'
    write_state(path, saved)
    start = {'lock': lock, 'enabled': [True] * 5 + [False]}
    with pytest.raises(StateFileError, match=match):
        StateStore(path).restore(start)


def test_under_a_lock_a_file_that_tightens_is_restored(tmp_path):
    path = tmp_path / 'state.json'
    write_state(path, {'max_torque': [0.1], **DISABLED})
    cfg = StateStore(path).restore({'lock': 'tighten_only'})
    assert cfg.tau_max.tolist() == [0.1] * 6 and cfg.enabled.tolist() == DISABLED['enabled']
    write_state(path, DISABLED)
    assert StateStore(path).restore({'lock': 'frozen'}).enabled.tolist() == DISABLED['enabled']
