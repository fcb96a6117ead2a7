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
Campaigns on real Dask clusters.

Determinism across worker counts, resume after Ctrl-C, a worker killed with SIGKILL, a bad
file refused, a scheduler reached by address.

The campaigns are short (5 s slews at 10 Hz, a few dozen runs) so that the cluster, not the
simulator, is what is tested. Every wait is bounded and polls (never a bare sleep).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from rw_allocator.campaign.engine import CampaignError, local_cluster, run_campaign
from rw_allocator.campaign.spec import load_spec, spec_from_dict, SpecError

ROOT = Path(__file__).resolve().parents[2]
CLI = str(Path(sys.executable).with_name('rw-allocator'))
#: columns that say where and how fast a run ran, not what it gave
PLACE = ['wall_s', 'cpu_s', 'worker']

SPEC = """
campaign: quick
scenario: slew30_z
runs: {runs}
seed: 11
parameters:
  allocation_law: {{grid: [linf, l2]}}
  failure.wheel: {{any_wheel: true}}
  failure.time: {{uniform: [0.5, 3.0]}}
  scenario.slew_axis_B: {{sphere: true}}
  scenario.slew_angle_deg: {{uniform: [1.0, 5.0]}}
  scenario.initial_wheel_speeds: {{normal: [0.0, 30.0], per_wheel: true}}
  scenario.duration: {duration}
  max_torque: {{uniform: [0.15, 0.25], per_wheel: true}}
requirements:
  final_error_deg: {{max: 1.0}}
"""


def write_spec(tmp_path, runs=6, duration=5.0) -> Path:
    path = tmp_path / 'quick.yaml'
    path.write_text(SPEC.format(runs=runs, duration=duration))
    return path


def table(out) -> pd.DataFrame:
    return pd.read_parquet(Path(out) / 'runs.parquet')


def wait_for(predicate, timeout, what):
    """Poll a condition (0.05 s apart) for at most ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


@pytest.fixture(scope='module')
def one_and_two(tmp_path_factory):
    """Run the same campaign on one worker and on two."""
    tmp = tmp_path_factory.mktemp('campaign')
    spec = load_spec(write_spec(tmp))
    got = {}
    for workers in (1, 2):
        got[workers] = run_campaign(spec, out=tmp / f'w{workers}', workers=workers,
                                    progress=None, report=workers == 2)
    return spec, got


def test_the_table_does_not_depend_on_the_worker_count(one_and_two):
    spec, got = one_and_two
    one, two = (got[w].frame().drop(columns=PLACE) for w in (1, 2))
    assert len(one) == spec.total_runs == 12
    assert list(one['run_id']) == list(range(12))
    pd.testing.assert_frame_equal(one, two)
    assert got[2].frame()['worker'].nunique() == 2          # both workers took runs
    assert (one['error'] == '').all()
    # the values are those of (seed, run id) alone, drawn where the campaign started
    for i in (0, 7, 11):
        run = spec.run(i)
        row = one.iloc[i]
        assert row['seed'] == run.seed
        assert row['failure.wheel'] == run.values['failure.wheel']
        np.testing.assert_array_equal(row['scenario.slew_axis_B'],
                                      run.values['scenario.slew_axis_B'])


def test_the_report_is_written(one_and_two):
    _, got = one_and_two
    out = got[2].out
    names = sorted(p.name for p in got[2].files)
    assert names == ['cdf.png', 'pass_map.png', 'runs.parquet', 'slew_time_box.png',
                     'summary.md']
    text = (out / 'summary.md').read_text()
    assert f'Pass rate: {got[2].passed} of 12' in text
    assert f'rw-allocator campaign {out} --rerun' in text
    for name in names:
        assert (out / name).stat().st_size > 0


def test_a_run_reruns_alone_to_the_same_figures(one_and_two):
    _, got = one_and_two
    out = got[1].out
    proc = subprocess.run([CLI, 'campaign', str(out), '--rerun', '5'], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    import json
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    row = table(out).iloc[5]
    for name, value in figures.items():
        assert (value is None and pd.isna(row[name])) or value == row[name], name


def test_ctrl_c_keeps_the_rows_and_resume_completes_the_table(tmp_path):
    spec = write_spec(tmp_path, runs=30, duration=10.0)
    out = tmp_path / 'out'
    proc = subprocess.Popen([CLI, 'campaign', str(spec), '--out', str(out), '--workers', '2'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: any((out / 'parts').glob('part-*.parquet')), 120, 'a first part')
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert 'interrupted' in err and '--resume' in err
    before = pd.concat([pd.read_parquet(p) for p in sorted((out / 'parts').glob('*.parquet'))])
    assert 0 < len(before) < 60
    again = subprocess.run([CLI, 'campaign', str(spec), '--out', str(out)],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and '--resume' in again.stderr     # never mixed silently
    done = subprocess.run([CLI, 'campaign', str(spec), '--out', str(out), '--resume',
                           '--workers', '2'], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    t = table(out)
    assert sorted(t['run_id']) == list(range(60))
    assert f'{60 - len(before)} run now' in done.stdout
    # a resumed table is the table of one uninterrupted run
    whole = run_campaign(load_spec(spec), out=tmp_path / 'whole', workers=2, progress=None,
                         report=False)
    pd.testing.assert_frame_equal(t.drop(columns=PLACE),
                                  whole.frame().drop(columns=PLACE))


def test_a_worker_killed_mid_campaign_loses_no_run(tmp_path):
    from distributed import Client
    spec = load_spec(write_spec(tmp_path, runs=20, duration=10.0))
    cluster = local_cluster(2, dashboard=False)
    client = Client(cluster)
    killed = []
    try:
        pids = client.run(os.getpid)
        victim_addr, victim = sorted(pids.items(), key=lambda item: item[1])[0]

        def kill_once():
            # kill the victim once rows are streaming and it holds runs of its own
            parts = list((tmp_path / 'out' / 'parts').glob('part-*.parquet'))
            if parts and not killed:
                held = client.processing(workers=[victim_addr]).get(victim_addr, ())
                if held:
                    done = sum(len(pd.read_parquet(p)) for p in parts)
                    os.kill(victim, signal.SIGKILL)
                    killed.append((victim, len(held), done))
            return bool(killed)

        import threading
        watcher = threading.Thread(target=wait_for, args=(kill_once, 120, 'a first part'))
        watcher.start()
        result = run_campaign(spec, client, out=tmp_path / 'out', progress=None,
                              report=False, flush_s=0.2)
        watcher.join(timeout=130)
    finally:
        client.close()
        cluster.close()
    assert len(killed) == 1 and killed[0][0] == victim
    _, held, done = killed[0]
    assert held >= 1 and done < 40       # killed mid-campaign, with runs on it
    t = result.frame()
    assert len(t) == 40 and t['run_id'].is_unique and sorted(t['run_id']) == list(range(40))
    assert (t['error'] == '').all()
    # the runs it held came back from the worker that took its place or the other one
    assert int(t['worker'].str.endswith(f':{victim}').sum()) < 40


@pytest.mark.parametrize('change, reason', [
    ({'parameters': {'max_torqe': 0.2}}, "unknown parameter 'max_torqe'"),
    ({'parameters': {'scenario.slew_angel_deg': 3.0}}, "unknown scenario field 'slew_angel_deg'"),
    ({'parameters': {'blend_k': {'uniform': [0.9, 0.1]}}}, 'uniform needs low <= high'),
    ({'parameters': {'blend_k': {'normal': [0.5, -1.0]}}}, 'normal std must be >= 0'),
    ({'parameters': {'symmetric.count': {'grid': [2, 6]}}}, 'run 0 (symmetric.count=2)'),
    ({'parameters': {'max_torque': {'uniform': [-0.2, 0.2], 'per_wheel': True}}},
     'invalid configuration: max_torque'),
    ({'scenario': 'slew_nowhere'}, 'scenario must be one of'),
    ({'requirements': {'slew_time': {'max': 1}}}, "unknown figure 'slew_time'"),
    ({'runs': 0}, 'runs must be an integer >= 1'),
    ({'parameters': [1, 2]}, 'parameters must be a mapping of name: value or dispersion'),
    ({'requirements': 'fast'}, 'requirements must be a mapping of figure: {min, max}'),
    ({'base': {'parameters': {'scenario.duration': 5.0}}},
     "base: invalid configuration: unknown parameter(s) ['scenario.duration']"),
    ({'parameters': {'failure.wheel': {'uniform': [0, 5.9]}}}, 'failure.wheel is a wheel index'),
    ({'parameters': {'scenario.power_limit': 0.0}},
     'scenario.power_limit is set by the node configuration: disperse the node parameter '
     "'power_limit'"),
    ({'parameters': {'blend_k': {'uniform': [0, 1]}, 'scenario.slew_axis_B': {'sphere': True}},
      'plots': {'map': ['blend_k', 'scenario.slew_axis_B']}},
     'plots.map names two of the parameters of one number each (blend_k)'),
])
def test_a_bad_campaign_file_is_refused_before_anything_runs(tmp_path, change, reason):
    import yaml
    doc = {'campaign': 'bad', 'scenario': 'slew30_z', 'runs': 2, 'seed': 1,
           'parameters': {'scenario.duration': 1.0}}
    doc.update(change)
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(SpecError, match=reason.replace('(', r'\(').replace(')', r'\)')
                       .replace('[', r'\[')):
        load_spec(path)
    out = tmp_path / 'out'
    proc = subprocess.run([CLI, 'campaign', str(path), '--out', str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) >= 1 and all(line.startswith('rw-allocator: error: ') for line in lines)
    assert any(reason in line for line in lines), lines
    assert not out.exists()                          # nothing ran, nothing written


def test_every_reason_of_a_bad_file_is_one_line(tmp_path):
    doc = {'campaign': 'bad', 'scenario': 'nowhere', 'runs': -1,
           'parameters': {'nope': 1, 'blend_k': {'uniform': [1, 0]}}}
    with pytest.raises(SpecError) as info:
        spec_from_dict(doc)
    assert len(info.value.reasons) == 4, info.value.reasons


def test_a_directory_of_another_campaign_is_refused(tmp_path, one_and_two):
    spec, got = one_and_two
    other = spec.with_runs(seed=12)
    with pytest.raises(CampaignError, match='holds another campaign'):
        run_campaign(other, out=got[1].out, workers=1, progress=None)


def start_scheduler(tmp_path, workers):
    """Start a scheduler and workers, each its own process on loopback; return (address, procs)."""
    import json
    bin_dir = Path(sys.executable).parent
    sched_file = tmp_path / 'scheduler.json'
    env = dict(os.environ, OMP_NUM_THREADS='1', OPENBLAS_NUM_THREADS='1')
    procs = [subprocess.Popen([str(bin_dir / 'dask'), 'scheduler', '--host', '127.0.0.1',
                               '--port', '0', '--no-dashboard', '--scheduler-file',
                               str(sched_file)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    wait_for(lambda: sched_file.exists() and 'address' in json.loads(
        sched_file.read_text() or '{}'), 60, 'the scheduler address')
    address = json.loads(sched_file.read_text())['address']
    for _ in range(workers):
        procs.append(subprocess.Popen(
            [str(bin_dir / 'dask'), 'worker', address, '--nthreads', '1', '--no-dashboard',
             '--no-nanny', '--host', '127.0.0.1'], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL))
    from distributed import Client
    with Client(address, timeout=30) as c:
        wait_for(lambda: len(c.scheduler_info()['workers']) == workers, 60,
                 f'{workers} workers')
    return address, procs


def stop(procs):
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()


def test_with_no_worker_left_the_watchdog_ends_the_campaign(tmp_path):
    from rw_allocator.campaign.engine import CampaignStalled
    address, procs = start_scheduler(tmp_path, 1)
    try:
        spec = load_spec(write_spec(tmp_path, runs=20, duration=10.0))
        out = tmp_path / 'out'

        def kill_worker():
            if any((out / 'parts').glob('part-*.parquet')):
                procs[1].kill()                  # no nanny: nothing starts it again
                return True
            return False

        import threading
        watcher = threading.Thread(target=wait_for, args=(kill_worker, 120, 'a first part'))
        watcher.start()
        with pytest.raises(CampaignStalled, match='no worker left and no run finished for 3 s'):
            run_campaign(spec, scheduler=address, out=out, progress=None, report=False,
                         stall_timeout_s=3.0, flush_s=0.2)
        watcher.join(timeout=130)
        done = pd.concat([pd.read_parquet(p) for p in (out / 'parts').glob('*.parquet')])
        assert 0 < len(done) < 40 and done['run_id'].is_unique    # kept for --resume
    finally:
        stop(procs)


def test_a_scheduler_by_address_runs_the_campaign(tmp_path):
    # a scheduler and two workers, each its own process on loopback, as on other hosts
    address, procs = start_scheduler(tmp_path, 2)
    try:
        spec = write_spec(tmp_path, runs=3)
        out = tmp_path / 'remote'
        proc = subprocess.run([CLI, 'campaign', str(spec), '--out', str(out), '--scheduler',
                               address], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert 'on 2 worker(s)' in proc.stderr
        t = table(out)
        assert sorted(t['run_id']) == list(range(6))
        assert t['worker'].nunique() == 2
        local = run_campaign(load_spec(spec), out=tmp_path / 'local', workers=1,
                             progress=None, report=False)
        pd.testing.assert_frame_equal(t.drop(columns=PLACE), local.frame().drop(columns=PLACE))
    finally:
        stop(procs)


def test_a_run_past_its_cpu_limit_and_a_run_that_raises_are_rows_with_their_error(tmp_path):
    import yaml
    from rw_allocator.campaign.execute import run_one
    doc = yaml.safe_load(SPEC.format(runs=2, duration=200.0))
    doc['time_limit_s'] = 0.05
    spec = spec_from_dict(doc, origin='limit')
    row = run_one(spec, spec.run(0))
    assert row['error'] == 'timeout' and row['passed'] is False
    assert row['slew_time_s'] is None and row['run_id'] == 0
    # a value the simulator refuses only while it runs: a failure of a wheel it does not have
    doc = yaml.safe_load(SPEC.format(runs=1, duration=2.0))
    doc['parameters']['failure.wheel'] = 7
    spec = spec_from_dict(doc, origin='raises', check_runs=0)
    row = run_one(spec, spec.run(0))
    assert row['error'] == ("ValueError: invalid scenario 'quick#0': failure wheel index must "
                            'be in 0..5, got 7')
    assert row['passed'] is False


def test_text_lists_and_vector_axes_are_columns_and_groups_of_the_report(tmp_path):
    import yaml
    from rw_allocator.campaign.execute import run_one
    from rw_allocator.campaign.report import write_report
    from rw_allocator.campaign.table import schema, to_table
    names = [f'rw{k}' for k in range(6)]
    doc = yaml.safe_load(SPEC.format(runs=1, duration=1.0))
    doc['parameters'] = {'wheel_names': names, 'scenario.duration': 1.0,
                         'scenario.slew_axis_B': {'grid': [[1, 0, 0], [0, 0, 1]]}}
    spec = spec_from_dict(doc, origin='lists')
    table = to_table([run_one(spec, spec.run(i)) for i in range(spec.total_runs)],
                     schema(spec))
    assert table.column('error').to_pylist() == ['', '']
    assert table.column('wheel_names').to_pylist() == [names, names]
    assert table.column('scenario.slew_axis_B').to_pylist() == [[1.0, 0.0, 0.0],
                                                                [0.0, 0.0, 1.0]]
    write_report(spec, table, tmp_path)
    text = (tmp_path / 'summary.md').read_text()
    for axis in ('[1, 0, 0]', '[0, 0, 1]'):
        assert f'| slew_axis_B={axis} | 1 |' in text, text


def test_the_momentum_fraction_is_of_the_absolute_wheel_momentum():
    from dataclasses import replace
    from rw_allocator.campaign.execute import figures
    from rw_allocator.sim.loop import simulate
    from rw_allocator.sim.scenarios import get_scenario
    res = simulate(replace(get_scenario('slew30_z'), duration=5.0))
    got = figures(res)
    # h = J (Omega + a.omega_B): not the relative speed's fraction while the body turns
    assert got['peak_momentum_fraction'] == pytest.approx(
        float(np.max(np.abs(res.h) / res.plant.h_max)), rel=1e-12)
    assert got['peak_momentum_fraction'] != pytest.approx(got['peak_speed_fraction'], rel=1e-6)


def test_the_local_cluster_serves_its_dashboard_on_loopback():
    from urllib.request import urlopen
    from distributed import Client
    cluster = local_cluster(1)
    try:
        with Client(cluster) as client:
            link = client.dashboard_link
            assert link.startswith('http://127.0.0.1:') and link.endswith('/status')
            with urlopen(link, timeout=30) as page:
                assert page.status == 200 and b'bokeh' in page.read().lower()
    finally:
        cluster.close()
