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

"""YAML from a stranger: refused before it is built, with one reason on one line."""

import os
from pathlib import Path

import pytest
from rw_allocator.config.bounded_yaml import (
    load_bounded, read_bounded, YamlBounds, YamlBoundsError, YamlSyntaxError)
from rw_allocator.config.params_file import load_config, load_params_file
from rw_allocator.runtime.config_topic import config_from_yaml, config_yaml
import yaml

ROOT = Path(__file__).resolve().parents[2]
SIX = ROOT / 'config' / 'six_wheel.yaml'


def billion_laughs(levels: int = 10, fan: int = 16) -> str:
    """Return a ~/config text whose wheel_names expand to fan**levels strings (1.5 kB)."""
    lines = ['node: /allocator_node', 'config_id: 0', 'lol0: &lol0 "lol"']
    for k in range(1, levels + 1):
        lines.append(f'lol{k}: &lol{k} [' + ', '.join([f'*lol{k - 1}'] * fan) + ']')
    lines.append(f'parameters: {{wheel_names: *lol{levels}}}')
    return '\n'.join(lines) + '\n'


def many_names(n: int = 20_000) -> str:
    """Return a ~/config text of the six-wheel configuration with n wheel names."""
    doc = yaml.safe_load(config_yaml(load_config(SIX), '/allocator_node'))
    doc['parameters']['wheel_names'] = [f'rw{k}' for k in range(n)]
    return yaml.safe_dump(doc, default_flow_style=None, width=1 << 20)


def nested(depth: int) -> str:
    """Return a flow mapping nested ``depth`` levels deep."""
    return '{a: ' * depth + '1' + '}' * depth


def one_line(exc) -> str:
    """Return the message of an exception, which must be one line."""
    text = str(exc.value)
    assert '\n' not in text, text
    return text


def test_billion_laughs_is_refused_at_its_first_anchor():
    text = billion_laughs()
    assert 1000 < len(text) < 2000
    with pytest.raises(ValueError, match=r'^~/config: YAML anchors and aliases are refused '
                                         r'\(&lol0 / \*lol0 at line 3\)$') as exc:
        config_from_yaml(text)
    one_line(exc)


def test_a_20000_name_config_is_refused_by_its_node_count():
    text = many_names()
    assert len(text) < 256 * 1024                # within the size bound: the count refuses it
    with pytest.raises(ValueError, match=r'^~/config: more than 8192 YAML nodes \(line \d+\)$'):
        config_from_yaml(text)


def test_the_shipped_config_reads_back():
    cfg = load_config(SIX)
    assert config_from_yaml(config_yaml(cfg, '/sc1/allocator_node')) == (
        cfg, '/sc1/allocator_node')


@pytest.mark.parametrize('text, bounds, message', [
    # an alias alone (no anchor in the document is a syntax error, so anchor it first)
    ('a: &x 1\nb: *x\n', YamlBounds(), r'^doc: YAML anchors and aliases are refused \(&x'),
    # an anchor without an alias is refused too: nothing needs one
    ('a: &x [1, 2]\n', YamlBounds(), r'^doc: YAML anchors and aliases are refused'),
    # nested one level deeper than allowed
    (nested(5), YamlBounds(max_depth=4), r'^doc: YAML nested deeper than 4 levels \(line 1\)$'),
    # more nodes than allowed: a mapping of 3 pairs is 7 nodes
    ('{a: 1, b: 2, c: 3}', YamlBounds(max_nodes=6), r'^doc: more than 6 YAML nodes'),
    # longer than allowed
    ('a: ' + 'x' * 100, YamlBounds(max_bytes=64), r'^doc: 103 bytes of YAML, at most 64'),
    # a syntax error: where, on one line
    ('a: [1,\n  b: ]\n  c\n', YamlBounds(), r'^doc: YAML syntax error at line 3, column 3: '),
    # an integer of 5,000 digits
    ('a: ' + '9' * 5000, YamlBounds(), r'^doc: a YAML value cannot be read: '),
    # a tag for a Python object
    ('a: !!python/object:os.system ls', YamlBounds(), r'^doc: YAML syntax error'),
])
def test_refusals_name_their_reason(text, bounds, message):
    with pytest.raises(YamlBoundsError, match=message) as exc:
        load_bounded(text, 'doc', bounds)
    one_line(exc)


def test_within_bounds_it_reads_as_safe_load():
    text = SIX.read_text()
    assert load_bounded(text, 'six') == yaml.safe_load(text)
    assert load_bounded(nested(4), 'doc', YamlBounds(max_depth=4)) == yaml.safe_load(nested(4))


def test_a_syntax_error_carries_its_detail():
    with pytest.raises(YamlSyntaxError) as exc:
        load_bounded('a: [', 'doc')
    assert exc.value.detail.startswith('syntax error at line 2, column 1: ')
    with pytest.raises(ValueError, match=r'^~/config: not YAML: syntax error at line 2, col'):
        config_from_yaml('node: [')


@pytest.mark.parametrize('make, message', [
    (lambda d: Path('/dev/zero'), r'^parameter file /dev/zero is not a regular file$'),
    (lambda d: d, r'is not a regular file$'),                           # a directory
    (lambda d: _fifo(d / 'fifo'), r'fifo is not a regular file$'),
    (lambda d: _sparse(d / 'big.yaml', 64 << 20), r'big.yaml has 67108864 bytes, at most '
                                                  r'1048576 are read$'),
    (lambda d: d / 'missing.yaml', r'^parameter file not found: .*missing.yaml$'),
    (lambda d: _bytes(d / 'latin1.yaml', b'a: \xe9\n'), r'latin1.yaml: not UTF-8 \(byte 3\)$'),
    (lambda d: _bytes(d / 'bl.yaml', billion_laughs().encode()),
     r'bl.yaml: YAML anchors and aliases are refused'),
])
def test_parameter_files_are_read_within_bounds(tmp_path, make, message):
    with pytest.raises(ValueError, match=message) as exc:
        load_params_file(make(tmp_path))
    one_line(exc)


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _sparse(path: Path, size: int) -> Path:
    with open(path, 'wb') as f:
        f.truncate(size)
    return path


def _bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_read_bounded_reads_a_regular_file(tmp_path):
    p = _bytes(tmp_path / 'ok.yaml', 'a: 1 # é\n'.encode())
    assert read_bounded(p, YamlBounds(max_bytes=10)) == 'a: 1 # é\n'       # 10 bytes
    with pytest.raises(YamlBoundsError, match=r'ok.yaml has 10 bytes, at most 9 are read'):
        read_bounded(p, YamlBounds(max_bytes=9))
