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
``rw-allocator demo``: the closed-loop ROS 2 demo (the README's main command).

Starts ``allocator_node`` (``config/six_wheel.yaml``, ``use_sim_time``), a bag recorder and
``sim_node`` as three processes on this machine's loopback only, runs the default scenario (the
six-wheel array, a 90 deg slew, wheel 6 failing half-way), stops them cleanly, draws the plots
of the simulator's run (the ``result.npz`` it wrote) and prints its summary, the files and the
recorded bag.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import Dict, List, Optional

from rw_allocator.bag.base import normalize_topic, STORAGES
from rw_allocator.runtime import topics
from rw_allocator.sim.result import load_result, RESULT_FILE, SUMMARY_FILE


#: The allocator node of the demo (no namespace): its private ``~/config`` is recorded, so
#: that ``rw-allocator replay`` of the bag needs no params file.
ALLOCATOR = '/allocator_node'

#: What ``sim_node`` publishes: the allocator's two inputs it drives and its own topics.
SIM_PUBLISHES = (topics.TORQUE_COMMAND, topics.WHEEL_SPEEDS, *topics.SIM_TOPICS)


def demo_topics(health: bool) -> tuple:
    """
    Return the topics the demo records: every topic the three processes publish.

    That is what ``sim_node`` publishes, the allocator's outputs and private outputs and
    ``/parameter_events`` (the wheel failure goes through the parameter service), all but
    ``/rosout``. Topics nobody publishes in the run are left out, since every subscription
    costs the recorder time on each message: ``wheel_speed_commands`` (momentum mode only; the
    demo's commands are torques), ``~/wheel_health`` without the health monitor and the
    allocator's other inputs.

    :param health: whether the allocator runs the health monitor (``health.mode`` not off)
    :return: absolute topic names
    """
    private = [name for name in topics.PRIVATE_OUTPUT_TOPICS
               if health or name != topics.WHEEL_HEALTH]
    return tuple(normalize_topic(name) for name in (
        *SIM_PUBLISHES,
        *(name for name in topics.OUTPUT_TOPICS if name != topics.WHEEL_SPEED_COMMANDS),
        *(topics.private(ALLOCATOR, name) for name in private),
        topics.PARAMETER_EVENTS))


#: The allocator's answers and per-step outputs (``sim_node`` pairs the answers with its
#: commands by stamp): the recorder must have subscribed to them before the first command
#: goes out, so that the bag has one of each per command.
RECORDED_ANSWERS = (topics.WHEEL_TORQUE_COMMANDS, topics.WHEEL_COMMANDS,
                    topics.ALLOCATION_STATUS, topics.ALLOCATION_FIELDS, topics.WHEEL_STATUS,
                    topics.ACHIEVED_TORQUE, topics.private(ALLOCATOR, topics.WHEEL_BOUNDS))

#: The topics with one message per tick of the run: what the recorder must have written in
#: full before it is stopped.
PER_TICK = (*SIM_PUBLISHES, *RECORDED_ANSWERS)


def find_config(name: str) -> Path:
    """
    Locate a shipped parameter file (source tree or installed share directory).

    :param name: file name in ``config/``
    :return: its path
    :raises FileNotFoundError: when it is in neither place
    """
    here = Path(__file__).resolve().parents[2] / 'config' / name     # the source tree
    if here.is_file():
        return here
    shared = Path(sys.prefix) / 'share' / 'rw_allocator' / 'config' / name
    if shared.is_file():
        return shared
    raise FileNotFoundError(f'config/{name} not found (looked in {here.parent} and '
                            f'{shared.parent})')


def _exe(name: str) -> List[str]:
    found = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if not found:
        raise FileNotFoundError(f'{name} is not installed (pip install -e . puts it next to '
                                f'{sys.executable})')
    return [found]


def _wait_for_subscriptions(log: Path, proc: subprocess.Popen, names, timeout: float = 60.0
                            ) -> None:
    """
    Wait (bounded) until the recorder's log says it subscribed to these topics.

    :param log: the recorder's log file
    :param proc: the recorder
    :param names: topic names (without the leading slash)
    :param timeout: longest wait [s]; after it the demo goes on (the bag check then says
        what is missing)
    """
    wanted = [f'subscribed to {normalize_topic(t)} ' for t in names]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        text = log.read_text(encoding='utf-8', errors='replace')
        if all(w in text for w in wanted):
            return
        time.sleep(0.05)
    print(f'demo: the recorder did not subscribe to {", ".join(names)} within {timeout:.0f} s',
          file=sys.stderr)


def _wait_for_recorded(log: Path, proc: subprocess.Popen, out: Path,
                       timeout: float = 30.0) -> None:
    """
    Wait (bounded) until the recorder has written one message per tick on every per-tick topic.

    A recorder on a loaded machine may lag behind ``sim_node``, and a sample lost on the way
    is sent again only after the writer's next heartbeat (seconds, on any topic): stopping the
    recorder once the answers are in would cut the tail of another topic.

    :param log: the recorder's log file (``--progress`` lines: ``recorded /topic=count ...``)
    :param proc: the recorder
    :param out: the demo's output directory (``sim_node``'s ``result.npz``: the tick count)
    :param timeout: longest wait [s]; after it the demo goes on (the bag check then says
        what was recorded)
    """
    if not (out / RESULT_FILE).is_file():
        return
    ticks = len(load_result(out / RESULT_FILE).t)
    patterns = [re.compile(rf'{re.escape(normalize_topic(name))}=(\d+)\b') for name in PER_TICK]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        text = log.read_text(encoding='utf-8', errors='replace')
        counts = [p.findall(text) for p in patterns]
        if all(c and int(c[-1]) >= ticks for c in counts):
            return
        time.sleep(0.1)
    print(f'demo: the recorder did not have {ticks} messages on every per-tick topic within '
          f'{timeout:.0f} s', file=sys.stderr)


def _health_on(config: Path) -> bool:
    """Return whether the allocator's parameter file turns the health monitor on."""
    from rw_allocator.config.params_file import load_config
    return load_config(config).health_mode != 'off'


def _stop(proc: subprocess.Popen, what: str, timeout: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            print(f'demo: {what} did not stop on SIGINT within {timeout:.0f} s: killed',
                  file=sys.stderr)
    return proc.returncode


def _plot_run(out: Path) -> bool:
    """
    Draw the plots of the run ``sim_node`` saved in ``out``.

    :param out: the demo's output directory
    :return: False when there is no run to plot
    """
    path = out / RESULT_FILE
    if not path.is_file():
        print(f'demo: sim_node wrote no {path}: no plots', file=sys.stderr)
        return False
    from rw_allocator.tools.plots.sim import write_plots
    for p in write_plots(load_result(path), out):
        print(f'wrote {p}')
    return True


def _check_bag(bag: Path, storage: str, out: Path) -> bool:
    """
    Read the recorded bag back whole and check it (counts per topic, CRCs); say so.

    ``rw-allocator record`` has verified it before renaming it into place; this is the
    demo's own check of what is on the disk now.

    :param bag: the bag directory
    :param storage: its storage plugin
    :param out: the demo's output directory
    :return: False when the bag is missing or damaged
    """
    from rw_allocator.bag.base import BagError
    from rw_allocator.bag.storage import verify_bag
    if not (bag / 'metadata.yaml').is_file():
        print(f'demo: no bag recorded at {bag} (see {out}/recorder.log)', file=sys.stderr)
        return False
    try:
        verified = verify_bag(bag)
    except BagError as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return False
    size = sum(p.stat().st_size for p in bag.iterdir())
    print(f'recorded {bag} ({storage}, {size / 1e6:.1f} MB), verified: {verified}')
    print(f'replay it: rw-allocator replay {bag} {out / "replayed"} --compare')
    return True


def friction_note(scenario: str, config: Path, summary: Dict[str, object]) -> Optional[str]:
    """
    Explain a torque direction error that the plant's uncompensated friction causes.

    The simulated wheels have bearing friction (the scenario's plant); an allocator whose
    parameter file does not model it, or does not feed it forward, commands the motor torques
    of the exact allocation, and the wheels deliver those plus the friction: the delivered body
    torque turns away from the command, inside the envelope too.

    :param scenario: the scenario ``sim_node`` ran
    :param config: the allocator's parameter file
    :param summary: the run's summary (``summary.json``)
    :return: the note, or None when there is nothing to explain
    """
    from rw_allocator.config.params_file import load_config
    from rw_allocator.sim.scenarios import get_scenario
    plant = get_scenario(scenario).friction()
    cfg = load_config(config)
    err = summary.get('max_direction_error_inside_deg')
    if not plant.active or err is None or (cfg.friction_feedforward and cfg.friction.active):
        return None
    modelled = ('models it with friction.feedforward off' if cfg.friction.active
                else 'does not model it (friction.* are 0)')
    return (f'max torque direction error, inside envelope {err:.1f} deg: the simulated wheels '
            f'have bearing friction (Coulomb {float(max(plant.coulomb)):g} N m, viscous '
            f'{float(max(plant.viscous)):g} N m s/rad) and {config.name} {modelled}, so the '
            f'allocator does not compensate it: the wheels deliver the commanded torques plus '
            f'their friction, and the body torque turns by that much. Without friction in the '
            f'plant the error is at rounding level; friction.* with friction.feedforward: '
            f'true compensate most of it (docs/real_wheels.md).')


def run_demo(out_dir: str, scenario: str = 'slew90_wheel6_fails',
             config: Optional[str] = None, record: bool = True,
             storage: str = 'mcap', duration: float = 0.0) -> int:
    """
    Run the closed-loop demo.

    :param out_dir: directory for the plots, ``summary.json``, the bag and the logs
    :param scenario: scenario name (``rw-allocator simulate --list``)
    :param config: allocator parameter file (default ``config/six_wheel.yaml``)
    :param record: record every topic into ``out_dir/bag``
    :param storage: bag storage, ``mcap`` or ``sqlite3``
    :param duration: simulated time [s], 0 for the scenario's own
    :return: exit status (0 when the simulation completed and everything stopped cleanly)
    """
    env: Dict[str, str] = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'     # never off this machine
    env.setdefault('ROS_DOMAIN_ID', '42')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / 'bag'
    if bag.exists():
        shutil.rmtree(bag)
    (out / RESULT_FILE).unlink(missing_ok=True)        # never plot a previous run
    cfg = Path(config) if config else find_config('six_wheel.yaml')
    t0 = time.monotonic()
    logs = {k: open(out / f'{k}.log', 'w', encoding='utf-8')
            for k in ('allocator_node', 'recorder')}
    procs: Dict[str, subprocess.Popen] = {}
    try:
        procs['allocator_node'] = subprocess.Popen(
            _exe('allocator_node') + ['--ros-args', '--params-file', str(cfg),
                                      '-p', 'use_sim_time:=true'],
            env=env, stdout=logs['allocator_node'], stderr=subprocess.STDOUT)
        wait_subs = 1
        if record:
            # the recorder subscribes to each topic as soon as a publisher appears; sim_node
            # waits for two subscribers (allocator and recorder) of its own topics before its
            # first tick, but cannot see whether the allocator's answers reach the recorder:
            # start it only once the recorder has subscribed to them (the allocator's writers
            # then match while sim_node starts)
            procs['recorder'] = subprocess.Popen(
                _exe('rw-allocator') + ['record', str(bag), '--storage', storage,
                                        '--use-sim-time', '--progress', '--topics',
                                        *demo_topics(_health_on(cfg))],
                env=env, stdout=logs['recorder'], stderr=subprocess.STDOUT)
            wait_subs = 2
            _wait_for_subscriptions(out / 'recorder.log', procs['recorder'], RECORDED_ANSWERS)
        sim = subprocess.run(
            _exe('sim_node') + ['--ros-args', '-p', f'scenario:={scenario}',
                                '-p', f'output_dir:={out}', '-p', 'mode:=fast',
                                '-p', f'wait_subscribers:={wait_subs}',
                                '-p', f'duration:={float(duration)}'],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            timeout=600)
        print(sim.stdout, end='')
        if record and sim.returncode == 0:
            _wait_for_recorded(out / 'recorder.log', procs['recorder'], out)
    finally:
        codes = {name: _stop(p, name) for name, p in reversed(list(procs.items()))}
        for f in logs.values():
            f.close()
    ok = sim.returncode == 0 and all(c == 0 for c in codes.values())
    if sim.returncode == 0:
        saved = out / SUMMARY_FILE
        note = saved.is_file() and friction_note(
            scenario, cfg, json.loads(saved.read_text(encoding='utf-8')))
        if note:
            print(f'note: {note}')
        ok = _plot_run(out) and ok
    wall = time.monotonic() - t0
    if record:
        ok = _check_bag(bag, storage, out) and ok
    for name, code in codes.items():
        if code != 0:
            print(f'demo: {name} exited with {code} (see {out}/{name}.log)', file=sys.stderr)
    print(f'demo: {"done" if ok else "FAILED"} in {wall:.1f} s wall time; output in {out}')
    return 0 if ok else 1


def add_demo_parser(subparsers) -> argparse.ArgumentParser:
    """
    Add the ``demo`` subcommand to ``rw-allocator``.

    :param subparsers: the subparsers of the main parser
    :return: the new parser
    """
    p = subparsers.add_parser(
        'demo', help='closed-loop ROS 2 demo: sim_node + allocator_node, recorded',
        description=__doc__.strip().splitlines()[2].strip() + ' ' + ' '.join(
            line.strip() for line in __doc__.strip().splitlines()[3:6]))
    p.add_argument('--out', default='out/demo', help='output directory (default out/demo)')
    p.add_argument('--scenario', default='slew90_wheel6_fails', help='scenario name')
    p.add_argument('--config', default=None, help='allocator parameter file')
    p.add_argument('--no-record', action='store_true', help='do not record a bag')
    p.add_argument('--storage', choices=STORAGES, default='mcap',
                   help='bag storage (default mcap)')
    p.add_argument('--duration', type=float, default=0.0,
                   help="simulated time [s] (default: the scenario's)")
    p.set_defaults(func=lambda a: run_demo(a.out, a.scenario, a.config, not a.no_record,
                                           a.storage, a.duration))
    return p
