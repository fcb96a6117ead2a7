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
Side by side: our exact L-inf allocation and Basilisk's rwMotorTorque / rwNullSpace.

A benchmark, not a test: nothing in CI imports it and it never fails on a number. Basilisk
(PyPI ``bsk``) lives in a venv of its own so that the project venv stays clean. From the
repository root::

    python3 -m venv .venv-bench
    .venv-bench/bin/pip install -r bench/requirements-basilisk.txt
    .venv-bench/bin/pip install --no-deps -e .
    .venv-bench/bin/python bench/bench_basilisk.py [--quick] [--markdown] [--seed N]

(with a downloaded wheel: ``.venv-bench/bin/pip install --find-links DIR -r ...``). Without
Basilisk the script says so and exits with status 0, so ``make bench`` (project venv) skips it.

The Basilisk flight-software modules are driven directly through their Python bindings
(``SelfInit``, ``Reset``, ``UpdateState`` on the C modules, stand-alone messages), the same
calls a ``SimulationBaseClass`` task makes. Every Basilisk number below is read from the
module's output message. Setup: the paper's symmetric six-wheel array at eta = 35.26 deg,
``tau_max = 0.2 N m``, ``h_max = 4 N m s``, and the five-wheel case with wheel 6 unavailable.
Sign convention, both sides: ``Lr`` (``torque_B``) is the torque on the body and the motor
torques satisfy ``Gs u = -Lr`` (``W u = -torque_B``).

Tables:

(a) Peak wheel torque for seeded commands inside the L2 (pseudo-inverse) torque envelope:
    ``max_k |u_k| / tau_max`` of rwMotorTorque and of our L-inf step, their ratio (the L-inf
    gain), the body torque each produces; and the capacity along seeded directions (how far
    each reaches before a wheel saturates).
(b) Body torque leaked with wheel 6 unavailable: rwMotorTorque -> rwNullSpace chained as in
    Basilisk's examples, against our ``AllocationStep`` with ``enabled[5] = False``.
(c) A rest-to-rest 90 deg slew on the project's simulator (rw_allocator.sim: Plant and the
    eigen-axis rate-limited PD SlewController, whose command saturates the wheels), allocated
    by our L-inf step or by rwMotorTorque (clipped per wheel, as Basilisk's
    reactionWheelStateEffector does, or scaled back along its direction); two gain sets.
(d) A power- and speed-limited rest-to-rest slew on Basilisk's own spacecraft hub and
    ``ReactionWheelStateEffector`` (``rwFactory.create('custom', ..., u_max, Omega_max,
    P_max)``, balanced wheels, one SimulationBaseClass task per command), the wheels started
    near ``Omega_max`` and ``P_max`` active, allocated by Basilisk's rwMotorTorque, by our
    bounds-aware L-inf (``AllocationStep(..., limits=WheelLimits)``) and by our L-inf without
    the limits: the angle between the commanded body torque and the delivered one (read back
    as ``u_current`` of each wheel's RWConfigLogMsg), split by whether the command was inside
    the current envelope, the delivered scale, the slew time and the off-axis rate; then the
    same closed loops on the project's plant (``rw_allocator.sim.dynamics.Plant``), compared
    with Basilisk's trajectory (body rate, wheel speeds, attitude).

A first table checks what the Basilisk modules do (minimum-norm inverse, no saturation,
availability handling, the null-space projector), measured on their outputs.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple

from benchlib import machine_report, parse_args, print_report, Table, unit_vectors
import numpy as np
from rw_allocator import allocator, WheelArray
from rw_allocator.allocation.bounded import BoundedAllocator
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.step import AllocationStep, StepInputs, StepSettings
from rw_allocator.control.wheel_limits import torque_bounds, WheelLimits
from rw_allocator.sim import scenarios
from rw_allocator.sim.controller import SlewController, SlewGains
from rw_allocator.sim.dynamics import (Plant, quat_conjugate, quat_from_rotation_vector,
                                       quat_multiply)
from rw_allocator.sim.result import SLEW_DONE_DEG

#: Spin-axis elevation of the paper's symmetric array [deg].
ELEVATION_DEG = 35.26438968
N_WHEELS = 6
TAU_MAX = 0.2          #: [N m]
H_MAX = 4.0            #: [N m s]
WHEEL_JS = 0.01        #: wheel spin inertia [kg m^2]; h_max is reached at 400 rad/s
#: Spacecraft inertia of the torque-limited slew [kg m^2]: small enough that the wheels' torque,
#: not their momentum, sets the slew time.
SC_INERTIA = np.diag([25.0, 30.0, 20.0])
UNAVAILABLE_WHEEL = 5  #: 0-based index of "wheel 6"

#: rwNullSpace gain K [N m / (rad/s)]: d = -K (Omega - Omega_d); ours: null_gain = K / Js.
OMEGA_GAIN = 1e-3

#: Slew: angle [rad]; gain sets of the project's slew law (rw_allocator.sim.controller): its
#: defaults, whose k_p |e| branch takes over below 2 alpha_max / k_p^2 (about 40 deg on the
#: small spacecraft), and a stiff set whose sqrt braking curve runs down to about 2.5 deg;
#: control period [s], RK4 substeps per period.
SLEW_ANGLE = math.radians(90.0)
DEFAULT_GAINS = SlewGains()
STIFF_GAINS = SlewGains(k_p=1.0, k_d=4.0, torque_margin=0.9)
SLEW_DT = 0.1
SLEW_SUBSTEPS = 2

#: (d) Power- and speed-limited slew on Basilisk's wheel model: Omega_max [rad/s] (below
#: h_max / Js = 400 rad/s, so the speed limit binds before the momentum limit), P_max [W],
#: initial wheel speeds [rad/s] (a null-space pattern of the symmetric array times a bias:
#: no body momentum), command period = Basilisk task period [s], simulated time [s].
D_MAX_SPEED = 380.0
D_POWER_LIMIT = 15.0
D_SPEED_PATTERN = np.array([1.0, -2.0 / 3.0, 0.0, 1.0 / 3.0, 0.0, -2.0 / 3.0])
D_SPEED_BIAS = 360.0
D_DT = 0.1
D_T_END = 200.0

#: Run sizes; --quick also leaves out the (long, momentum-limited) project-spacecraft slews.
FULL = {'commands': 2000, 'directions': 20000, 'leak_cases': 500, 'grid': 4000,
        'project_slews': True}
QUICK = {'commands': 200, 'directions': 2000, 'leak_cases': 50, 'grid': 1000,
         'project_slews': False}


# ---------------------------------------------------------------------- Basilisk
def import_basilisk():
    """
    Import the Basilisk modules this benchmark drives.

    :return: the modules, or None (after saying why) when Basilisk is not importable
    """
    try:
        from Basilisk.architecture import messaging
        from Basilisk.fswAlgorithms import rwMotorTorque, rwNullSpace
        from Basilisk.simulation import reactionWheelStateEffector, spacecraft
        from Basilisk.utilities import macros, simIncludeRW, SimulationBaseClass
    except ImportError as exc:
        print(f'bench_basilisk: Basilisk is not importable ({exc}); skipped.\n'
              'Install it in a separate venv (see the top of bench/bench_basilisk.py):\n'
              '    python3 -m venv .venv-bench\n'
              '    .venv-bench/bin/pip install -r bench/requirements-basilisk.txt\n'
              '    .venv-bench/bin/pip install --no-deps -e .\n'
              '    .venv-bench/bin/python bench/bench_basilisk.py', file=sys.stderr)
        return None
    try:
        from importlib.metadata import version
        bsk_version = version('bsk')
    except Exception:  # noqa: B902  (any metadata problem: fall back to the package)
        import Basilisk
        bsk_version = str(getattr(Basilisk, '__version__', '?'))
    try:
        from Basilisk import _buildInfoData
        revision = _buildInfoData.buildInfoData['artifact']['sourceRevision']
    except Exception:  # noqa: B902
        revision = '?'
    return BasiliskModules(bsk_version, revision, messaging, rwMotorTorque, rwNullSpace,
                           SimulationBaseClass, macros, spacecraft, reactionWheelStateEffector,
                           simIncludeRW)


@dataclass(frozen=True)
class BasiliskModules:
    """The imported Basilisk modules and their version."""

    version: str
    revision: str
    messaging: Any
    rwMotorTorque: Any          # noqa: N815  (Basilisk's module name)
    rwNullSpace: Any            # noqa: N815
    SimulationBaseClass: Any    # noqa: N815
    macros: Any
    spacecraft: Any
    reactionWheelStateEffector: Any  # noqa: N815
    simIncludeRW: Any           # noqa: N815


class BasiliskRwMotorTorque:
    """Basilisk's rwMotorTorque module (C), driven directly through its bindings."""

    def __init__(self, bsk, array: WheelArray, available: Sequence[bool]):
        """
        Configure the module: three body control axes, the array, optional availability.

        :param bsk: the modules from :func:`import_basilisk`
        :param array: every configured wheel
        :param available: per wheel; an RWAvailability message is connected when any is False
        """
        msg, rw_motor_torque = bsk.messaging, bsk.rwMotorTorque
        self.n = array.n
        self.module = rw_motor_torque.rwMotorTorque()
        self.module.ModelTag = 'rwMotorTorque'
        self.module.controlAxes_B = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        cfg = msg.RWArrayConfigMsgPayload()
        cfg.GsMatrix_B = [float(x) for x in array.axes.reshape(-1)]
        cfg.JsList = [WHEEL_JS] * self.n
        cfg.uMax = [float(x) for x in array.tau_max]
        cfg.numRW = self.n
        self._cfg_msg = msg.RWArrayConfigMsg().write(cfg)
        self._cmd = msg.CmdTorqueBodyMsgPayload()
        self._cmd_msg = msg.CmdTorqueBodyMsg().write(self._cmd)
        self.module.rwParamsInMsg.subscribeTo(self._cfg_msg)
        self.module.vehControlInMsg.subscribeTo(self._cmd_msg)
        self._avail_msg = None
        if not all(available):
            av = msg.RWAvailabilityMsgPayload()
            av.wheelAvailability = [rw_motor_torque.AVAILABLE if a else
                                    rw_motor_torque.UNAVAILABLE for a in available]
            self._avail_msg = msg.RWAvailabilityMsg().write(av)
            self.module.rwAvailInMsg.subscribeTo(self._avail_msg)
        self.module.SelfInit()
        self.module.Reset(0)
        self._tick = 0

    @property
    def out_msg(self):
        """Return the module's ArrayMotorTorque output message (to chain rwNullSpace)."""
        return self.module.rwMotorTorqueOutMsg

    def write(self, torque_B: np.ndarray) -> int:
        """
        Write a body torque command Lr and run one update.

        :param torque_B: Lr [N m], torque on the body
        :return: the update time [ns] used
        """
        self._tick += 1
        self._cmd.torqueRequestBody = [float(x) for x in torque_B]
        self._cmd_msg.write(self._cmd, self._tick)
        self.module.UpdateState(self._tick)
        return self._tick

    def __call__(self, torque_B: np.ndarray) -> np.ndarray:
        """
        Map a body torque to motor torques.

        :param torque_B: Lr [N m], (3,)
        :return: motor torques u [N m], (n,), read from rwMotorTorqueOutMsg
        """
        self.write(torque_B)
        return np.array(self.module.rwMotorTorqueOutMsg.read().motorTorque[:self.n])


class BasiliskNullSpace:
    """rwMotorTorque -> rwNullSpace, chained as in Basilisk's examples."""

    def __init__(self, bsk, array: WheelArray, available: Sequence[bool], gain: float,
                 null_wheels: Optional[Sequence[int]] = None):
        """
        Chain the two modules.

        :param bsk: the modules from :func:`import_basilisk`
        :param array: every configured wheel
        :param available: per-wheel availability given to rwMotorTorque
        :param gain: rwNullSpace ``OmegaGain`` [N m / (rad/s)]
        :param null_wheels: wheels listed in rwNullSpace's RWConstellation message (default:
            all, as the examples build it from the same wheel list); rwNullSpace indexes
            speeds and torques by position, so a subset must be the leading wheels
        """
        msg, rw_null_space = bsk.messaging, bsk.rwNullSpace
        self.n = array.n
        self.torque = BasiliskRwMotorTorque(bsk, array, available)
        idx = list(range(self.n)) if null_wheels is None else list(null_wheels)
        if idx != list(range(len(idx))):
            raise ValueError('rwNullSpace indexes wheels by position: give leading wheels')
        self.module = rw_null_space.rwNullSpace()
        self.module.ModelTag = 'rwNullSpace'
        self.module.OmegaGain = gain
        con = msg.RWConstellationMsgPayload()
        con.numRW = len(idx)
        elements = []
        for k in idx:
            e = msg.RWConfigElementMsgPayload()
            e.gsHat_B = [float(x) for x in array.axes[k]]
            e.Js = WHEEL_JS
            e.uMax = float(array.tau_max[k])
            elements.append(e)
        con.reactionWheels = elements
        self._con_msg = msg.RWConstellationMsg().write(con)
        self._speeds = msg.RWSpeedMsgPayload()
        self._speed_msg = msg.RWSpeedMsg().write(self._speeds)
        self.module.rwConfigInMsg.subscribeTo(self._con_msg)
        self.module.rwSpeedsInMsg.subscribeTo(self._speed_msg)
        self.module.rwMotorTorqueInMsg.subscribeTo(self.torque.out_msg)
        self.module.SelfInit()
        self.module.Reset(0)
        self.tau = np.array(self.module.tau[:len(idx) ** 2]).reshape(len(idx), len(idx))

    def __call__(self, torque_B: np.ndarray, speeds: np.ndarray) -> Tuple[np.ndarray, ...]:
        """
        Run both modules once.

        :param torque_B: Lr [N m], (3,)
        :param speeds: wheel speeds Omega [rad/s], (n,)
        :return: (rwMotorTorque output (n,), rwNullSpace output (n,)) [N m]
        """
        tick = self.torque.write(torque_B)
        self._speeds.wheelSpeeds = [float(x) for x in speeds]
        self._speed_msg.write(self._speeds, tick)
        self.module.UpdateState(tick)
        u_ctrl = np.array(self.torque.out_msg.read().motorTorque[:self.n])
        u = np.array(self.module.rwMotorTorqueOutMsg.read().motorTorque[:self.n])
        return u_ctrl, u


# ---------------------------------------------------------------------- ours
class Ours:
    """Our allocation step in torque mode (the node's per-tick call)."""

    def __init__(self, array: WheelArray, available: Sequence[bool], null_gain: float = 0.0,
                 wheel_inertia: float = WHEEL_JS, limits: Optional[WheelLimits] = None,
                 dt: float = SLEW_DT):
        """
        Build the step.

        :param array: every configured wheel
        :param available: per-wheel ``enabled``
        :param null_gain: null-space feedback gain [1/s] (used only when speeds are given)
        :param wheel_inertia: wheel spin inertia [kg m^2]
        :param limits: the wheels' speed-, power- and momentum-dependent limits (default: the
            array's tau_max and h_max only)
        :param dt: command period [s], the horizon of the speed and momentum headroom
        """
        self.step = AllocationStep(array, wheel_inertia, enabled=list(available),
                                   settings=StepSettings(null_gain=null_gain), limits=limits)
        self.dt = dt

    def __call__(self, torque_B: np.ndarray, speeds: Optional[np.ndarray] = None):
        """
        Run one tick.

        :param torque_B: [N m], (3,)
        :param speeds: wheel speeds [rad/s] or None (feed-forward only)
        :return: (u (n,) [N m], report)
        """
        u, _, report = self.step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds,
                                                 tach_age=0.0, dt=self.dt))
        return u, report


# ---------------------------------------------------------------------- helpers
def fibonacci_sphere(count: int) -> np.ndarray:
    """
    Return a deterministic, nearly uniform set of unit vectors.

    :param count: number of vectors
    :return: (count, 3)
    """
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    phi = math.pi * (1.0 + math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def l2_capacity(array: WheelArray, available: Sequence[bool], dirs: np.ndarray) -> np.ndarray:
    """
    Independent numpy reference: pseudo-inverse capacity of the available wheels.

    :param array: every configured wheel
    :param available: per wheel
    :param dirs: unit directions (N, 3)
    :return: (N,) [N m]
    """
    idx = np.nonzero(available)[0]
    pinv = np.linalg.pinv(array.W[:, idx])
    return 1.0 / np.max(np.abs(dirs @ pinv.T) / array.tau_max[idx], axis=1)


def peak(u: np.ndarray, array: WheelArray) -> float:
    """Return ``max_k |u_k| / tau_max_k``."""
    return float(np.max(np.abs(u) / array.tau_max))


def stats(x: Sequence[float]) -> Tuple[float, float, float]:
    """Return (min, median, max)."""
    a = np.asarray(x, dtype=float)
    return float(a.min()), float(np.median(a)), float(a.max())


def configs(array: WheelArray) -> List[Tuple[str, List[bool]]]:
    """Return the two wheel configurations: all six, and wheel 6 unavailable."""
    five = [True] * array.n
    five[UNAVAILABLE_WHEEL] = False
    return [('6 wheels', [True] * array.n), ('5 wheels (6 off)', five)]


# ---------------------------------------------------------------------- checks
def run_in_task(bsk, array: WheelArray, torque_B: np.ndarray) -> np.ndarray:
    """
    Run rwMotorTorque once inside a minimal SimulationBaseClass (one process, one task).

    :param bsk: the modules from :func:`import_basilisk`
    :param array: the wheels (all available)
    :param torque_B: Lr [N m]
    :return: motor torques [N m], (n,)
    """
    msg = bsk.messaging
    sim = bsk.SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess('fswProcess')
    proc.addTask(sim.CreateNewTask('fswTask', bsk.macros.sec2nano(SLEW_DT)))
    module = bsk.rwMotorTorque.rwMotorTorque()
    module.ModelTag = 'rwMotorTorque'
    module.controlAxes_B = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    sim.AddModelToTask('fswTask', module)
    cfg = msg.RWArrayConfigMsgPayload()
    cfg.GsMatrix_B = [float(x) for x in array.axes.reshape(-1)]
    cfg.JsList = [WHEEL_JS] * array.n
    cfg.uMax = [float(x) for x in array.tau_max]
    cfg.numRW = array.n
    cfg_msg = msg.RWArrayConfigMsg().write(cfg)
    cmd = msg.CmdTorqueBodyMsgPayload()
    cmd.torqueRequestBody = [float(x) for x in torque_B]
    cmd_msg = msg.CmdTorqueBodyMsg().write(cmd)
    module.rwParamsInMsg.subscribeTo(cfg_msg)
    module.vehControlInMsg.subscribeTo(cmd_msg)
    sim.InitializeSimulation()
    sim.ConfigureStopTime(0)
    sim.ExecuteSimulation()
    return np.array(module.rwMotorTorqueOutMsg.read().motorTorque[:array.n])


def behaviour_checks(bsk, array: WheelArray, markdown: bool) -> None:
    """Print what the Basilisk modules do, measured on their outputs."""
    table = Table('Basilisk behaviour, measured on the module outputs',
                  ['check', 'measured', 'meaning'])
    five = configs(array)[1][1]
    rng = np.random.default_rng(7)
    cmds = unit_vectors(50, rng) * 0.3
    # 1. rwMotorTorque = minimum-norm inverse over the available wheels, unavailable -> 0
    for name, avail in configs(array):
        rwm = BasiliskRwMotorTorque(bsk, array, avail)
        idx = np.nonzero(avail)[0]
        pinv = np.linalg.pinv(array.W[:, idx])
        err = 0.0
        off = 0.0
        for c in cmds:
            u = rwm(c)
            ref = np.zeros(array.n)
            ref[idx] = -pinv @ c
            err = max(err, float(np.max(np.abs(u - ref))))
            off = max(off, float(np.max(np.abs(u[~np.asarray(avail)]), initial=0.0)))
        table.add(f'rwMotorTorque == -pinv(Gs_avail) Lr, {name}', f'{err:.1e} N m',
                  'minimum-norm (L2) inverse')
        if not all(avail):
            table.add('rwMotorTorque |u| on the unavailable wheel', f'{off:.1e} N m',
                      'unavailable wheel gets exactly 0')
    # the direct binding calls give what a SimulationBaseClass task gives
    sim_u = run_in_task(bsk, array, cmds[1])
    direct = BasiliskRwMotorTorque(bsk, array, [True] * array.n)(cmds[1])
    table.add('direct Reset/UpdateState == SimulationBaseClass task',
              f'{np.max(np.abs(sim_u - direct)):.1e} N m', 'same module, same output')
    # 2. no saturation: a command at twice the L2 capacity comes out at twice uMax
    rwm = BasiliskRwMotorTorque(bsk, array, [True] * array.n)
    d = cmds[0] / np.linalg.norm(cmds[0])
    cap = l2_capacity(array, [True] * array.n, d[None])[0]
    table.add('rwMotorTorque max|u|/uMax at 2x its capacity',
              f'{peak(rwm(2.0 * cap * d), array):.3f}', 'uMax is ignored: no saturation')
    # 3. rank-deficient availability: fewer available wheels than control axes -> zero output
    two = [True, True] + [False] * (array.n - 2)
    rwm2 = BasiliskRwMotorTorque(bsk, array, two)
    u2 = rwm2(np.array([0.1, 0.0, 0.0]))
    table.add('rwMotorTorque, 2 wheels available, Lr = 0.1 x',
              f'max|u| = {np.max(np.abs(u2)):.1e}', 'silently zero (no error)')
    # 4. rwNullSpace: projector over every wheel of its RWConstellation, no availability input
    chain = BasiliskNullSpace(bsk, array, five, OMEGA_GAIN)
    W = array.W
    tau_ref = np.eye(array.n) - W.T @ np.linalg.inv(W @ W.T) @ W
    table.add('rwNullSpace tau == I - Gs^T (Gs Gs^T)^-1 Gs, all 6',
              f'{np.max(np.abs(chain.tau - tau_ref)):.1e}', 'built from all 6 wheels')
    speeds = np.array([50.0, -80.0, 120.0, -30.0, 60.0, 200.0])
    u_ctrl, u = chain(np.array([0.1, -0.05, 0.02]), speeds)
    ref = u_ctrl - OMEGA_GAIN * (tau_ref @ speeds)
    table.add('rwNullSpace u == u_ctrl + tau (-K Omega)', f'{np.max(np.abs(u - ref)):.1e} N m',
              'availability not consulted')
    table.add('rwNullSpace u_6 (wheel 6 unavailable, 200 rad/s)',
              f'{u[UNAVAILABLE_WHEEL]:+.4f} N m', 'commands the unavailable wheel')
    table.show(markdown)


# ---------------------------------------------------------------------- (a)
def part_a(bsk, array: WheelArray, cfg: dict, rng: np.random.Generator, markdown: bool) -> None:
    """Peak wheel torque inside the L2 envelope, body torque, and capacity over directions."""
    table = Table(
        f"(a) Commands inside the L2 torque envelope ({cfg['commands']} seeded): "
        f'peak wheel torque max|u_k|/tau_max',
        ['config', 'Basilisk med', 'ours med', 'ratio min', 'ratio med', 'ratio max',
         'ours > theirs', 'Basilisk |Gs u + Lr|', 'ours |W u + Lr|'],
        notes=['ratio = Basilisk peak / our peak, per command (>= 1: the L-inf gain). Commands: '
               'uniform directions, magnitude U(0.05, 1) x the L2 capacity along them',
               '(numpy pinv of the available wheels). ours > theirs: commands where our peak '
               'exceeds Basilisk by more than 1e-12. Body-torque columns: max over commands '
               '[N m].'])
    cap_table = Table(
        f"(a) Capacity along {cfg['directions']} seeded directions: torque reached before any "
        'wheel saturates [N m]',
        ['config', 'Basilisk min', 'exact L2 min', 'ours min', 'exact min', 'ratio min',
         'ratio med', 'ratio max', 'worst-dir ratio'],
        notes=['Basilisk: tau_max / max|u(d)| of rwMotorTorque at unit Lr = d (it is linear); '
               'ours: 1 / peak of our L-inf values at unit d.',
               'ratio = ours / Basilisk per direction; worst-dir ratio = our min / Basilisk min; '
               'exact mins: Envelope.l2_min_capacity and min_capacity of the available '
               'wheels.'])
    for name, avail in configs(array):
        rwm = BasiliskRwMotorTorque(bsk, array, avail)
        ours = Ours(array, avail)
        dirs = unit_vectors(cfg['commands'], rng)
        mags = l2_capacity(array, avail, dirs) * rng.uniform(0.05, 1.0, cfg['commands'])
        pb, po, ratio = [], [], []
        err_b = err_o = 0.0
        worse = 0
        for c in dirs * mags[:, None]:
            ub = rwm(c)
            uo, _ = ours(c)
            pb.append(peak(ub, array))
            po.append(peak(uo, array))
            ratio.append(pb[-1] / po[-1])
            worse += po[-1] > pb[-1] + 1e-12
            err_b = max(err_b, float(np.linalg.norm(array.W @ ub + c)))
            err_o = max(err_o, float(np.linalg.norm(array.W @ uo + c)))
        r = stats(ratio)
        table.add(name, f'{np.median(pb):.3f}', f'{np.median(po):.3f}', f'{r[0]:.3f}',
                  f'{r[1]:.3f}', f'{r[2]:.3f}', worse, f'{err_b:.1e}', f'{err_o:.1e}')
        # capacity over directions
        dirs = unit_vectors(cfg['directions'], rng)
        cap_b = np.array([1.0 / peak(rwm(d), array) for d in dirs])
        idx = np.nonzero(avail)[0]
        sub = array.subset(idx)
        lin = allocator(sub, 'linf', 'torque')
        cap_o = 1.0 / np.max(np.abs(lin.values(-dirs)) / sub.tau_max, axis=1)
        rc = stats(cap_o / cap_b)
        env = Envelope(sub, 'torque')
        cap_table.add(name, f'{cap_b.min():.4f}', f'{env.l2_min_capacity:.4f}',
                      f'{cap_o.min():.4f}', f'{env.min_capacity:.4f}', f'{rc[0]:.3f}',
                      f'{rc[1]:.3f}', f'{rc[2]:.3f}', f'{cap_o.min() / cap_b.min():.3f}')
    table.show(markdown)
    cap_table.show(markdown)


# ---------------------------------------------------------------------- (b)
def part_b(bsk, array: WheelArray, cfg: dict, rng: np.random.Generator, markdown: bool) -> None:
    """Body torque leaked with wheel 6 unavailable: rwMotorTorque + rwNullSpace vs ours."""
    five = configs(array)[1][1]
    m = cfg['leak_cases']
    chain = BasiliskNullSpace(bsk, array, five, OMEGA_GAIN)
    chain5 = BasiliskNullSpace(bsk, array, five, OMEGA_GAIN,
                               null_wheels=list(range(UNAVAILABLE_WHEEL)))
    ours = Ours(array, five, null_gain=OMEGA_GAIN / WHEEL_JS)
    W = array.W
    off = UNAVAILABLE_WHEEL
    on = np.asarray(five)
    rows: Dict[str, Dict[str, List[float]]] = {'bsk': {}, 'bsk5': {}, 'ours': {}}

    def rec(who: str, key: str, value: float) -> None:
        rows[who].setdefault(key, []).append(value)

    dirs = unit_vectors(m, rng)
    mags = l2_capacity(array, five, dirs) * rng.uniform(0.2, 0.8, m)
    for c, lr in zip(dirs, mags):
        torque_B = c * lr
        speeds = rng.uniform(-200.0, 200.0, array.n)
        speeds[off] = rng.uniform(100.0, 300.0)
        for who, run in (('bsk', chain), ('bsk5', chain5)):
            u_ctrl, u = run(torque_B, speeds)
            dead = u.copy()
            dead[off] = 0.0                      # wheel 6 produces no torque
            clipped = np.clip(dead, -array.tau_max, array.tau_max)
            rec(who, 'u6', abs(u[off]))
            rec(who, 'cmd', float(np.linalg.norm(W @ u + torque_B)))
            rec(who, 'ctrl', float(np.linalg.norm(W @ u_ctrl + torque_B)))
            rec(who, 'dead', float(np.linalg.norm(W @ dead + torque_B)))
            rec(who, 'rel', float(np.linalg.norm(W @ dead + torque_B)) / lr)
            rec(who, 'clip', float(np.linalg.norm(W @ clipped + torque_B)))
            rec(who, 'null', float(np.linalg.norm((u - u_ctrl)[on])))
            rec(who, 'peak', peak(u[on], array.subset(np.nonzero(on)[0])))
        u, report = ours(torque_B, speeds)
        dead = u.copy()
        dead[off] = 0.0
        clipped = np.clip(dead, -array.tau_max, array.tau_max)
        rec('ours', 'u6', abs(u[off]))
        rec('ours', 'cmd', float(np.linalg.norm(W @ u + torque_B)))
        rec('ours', 'ctrl', float(np.linalg.norm(W @ (u - report.null_space_torque) + torque_B)))
        rec('ours', 'dead', float(np.linalg.norm(W @ dead + torque_B)))
        rec('ours', 'rel', float(np.linalg.norm(W @ dead + torque_B)) / lr)
        rec('ours', 'clip', float(np.linalg.norm(W @ clipped + torque_B)))
        rec('ours', 'null', float(np.linalg.norm(report.null_space_torque[on])))
        rec('ours', 'peak', peak(u[on], array.subset(np.nonzero(on)[0])))

    def cell(who: str, key: str, fmt: str = '{:.1e}') -> str:
        _, med, mx = stats(rows[who][key])
        return f'{fmt.format(med)} / {fmt.format(mx)}'

    table = Table(
        f'(b) Wheel 6 unavailable, {m} seeded cases: body torque leaked (median / max) [N m]',
        ['quantity', 'Basilisk chain', 'Basilisk, rwNullSpace on 5', 'ours'],
        notes=[f'Lr: uniform directions, 0.2-0.8 x the 5-wheel L2 capacity; speeds U(-200, 200) '
               f'rad/s, wheel 6 U(100, 300) rad/s; Js = {WHEEL_JS} kg m^2.',
               f'Basilisk chain: rwMotorTorque (RWAvailability: wheel 6 UNAVAILABLE) -> '
               f'rwNullSpace (RWConstellation of all 6, OmegaGain K = {OMEGA_GAIN:g} '
               f'N m s/rad).',
               'Basilisk, rwNullSpace on 5: the same, its RWConstellation holding wheels 1-5 '
               'only (works here because wheel 6 is last;',
               'rwNullSpace indexes by position). Ours: AllocationStep, enabled[5] = False, '
               f'null_gain = K / Js = {OMEGA_GAIN / WHEEL_JS:g} 1/s.',
               '"wheel 6 dead": the body torque when wheel 6 produces no torque (its command '
               'dropped); "+ clip": also every wheel clipped at tau_max,',
               'as the Basilisk reactionWheelStateEffector does with u_max set. The leak is '
               '|g_6 u_6| = |u_6| = K |(row 6 of tau) . Omega|: linear in K and the speeds.'])
    spec = [('|u_6| commanded to the unavailable wheel', 'u6'),
            ('|Gs u + Lr|, all 6 commands counted', 'cmd'),
            ('|Gs u_ctrl + Lr|, before the null-space term', 'ctrl'),
            ('|Gs u + Lr|, wheel 6 dead (leak)', 'dead'),
            ('leak / |Lr|, wheel 6 dead', 'rel'),
            ('|Gs u + Lr|, wheel 6 dead + clip at tau_max', 'clip'),
            ('null-space torque |u_null| on wheels 1-5', 'null'),
            ('max|u_k|/tau_max on wheels 1-5', 'peak')]
    for label, key in spec:
        fmt = '{:.3f}' if key in ('rel', 'peak') else '{:.1e}'
        table.add(label, cell('bsk', key, fmt), cell('bsk5', key, fmt), cell('ours', key, fmt))
    table.show(markdown)


# ---------------------------------------------------------------------- (c)
def slew_axis(array: WheelArray, avail: Sequence[bool], grid: int,
              inertia_B: np.ndarray) -> Tuple[np.ndarray, ...]:
    """
    Pick the torque direction where our capacity exceeds the L2 one the most.

    Among grid directions within 1e-3 of the largest ratio, the one with the largest L-inf
    capacity. The slew axis e is along ``I_B^-1 d`` so that the eigen-axis torque (and the
    wheel momentum) ``I_B e`` is along d. With equal ``h_max / tau_max`` on every wheel the
    momentum envelope is the torque envelope scaled, so d is the best momentum direction too.

    :return: (slew axis e, torque direction d, L-inf capacity, L2 capacity)
    """
    idx = np.nonzero(avail)[0]
    env = Envelope(array.subset(idx), 'torque')
    dirs = fibonacci_sphere(grid)
    cap = env.capacity(dirs)
    cap2 = l2_capacity(array, avail, dirs)
    ratio = cap / cap2
    near = np.nonzero(ratio >= ratio.max() - 1e-3)[0]
    k = int(near[np.argmax(cap[near])])
    d = dirs[k]
    e = np.linalg.solve(inertia_B, d)
    return e / np.linalg.norm(e), d, float(cap[k]), float(cap2[k])


def bench_plant(array: WheelArray, wheel_inertia, inertia_B: np.ndarray,
                friction: Optional[FrictionModel] = None) -> Plant:
    """
    Build the plant of (c): Basilisk's limiting with u_max = tau_max, Omega_max = h_max / Js.

    :param array: the wheels
    :param wheel_inertia: Js [kg m^2], scalar or (n,)
    :param inertia_B: spacecraft inertia without the wheels' spin inertia [kg m^2]
    :param friction: the wheels' friction (default none)
    :return: the plant
    """
    limits = WheelLimits.of(array.n, max_torque=array.tau_max, max_momentum=array.h_max,
                            inertia=wheel_inertia,
                            max_speed=array.h_max / np.asarray(wheel_inertia, dtype=float))
    return Plant(array, wheel_inertia, inertia_B, limits=limits, friction=friction)


def slew(plant: Plant, avail: Sequence[bool], allocate, controller: SlewController,
         t_end: float) -> dict:
    """
    Run the rest-to-rest slew with one allocation, on the project's plant (sim/dynamics.py).

    The tick is the one of :func:`rw_allocator.sim.loop.simulate` (slew law, allocation,
    zero-order hold, ``Plant.applied_torque`` per RK4 substep: Basilisk's limiting, here clip at
    u_max = tau_max and no outward torque at Omega_max = h_max / Js, see :func:`bench_plant`),
    with the allocation passed in so that Basilisk's module can take its place.

    :param plant: spacecraft and wheels
    :param avail: per wheel; an unavailable wheel is failed in the plant (no torque)
    :param allocate: callable Lr -> motor torques u (n,)
    :param controller: the slew law
    :param t_end: simulated time [s]
    :return: slew time to SLEW_DONE_DEG [s] (inf if not settled), time to 1 deg, peaks
    """
    n = plant.n
    effectiveness = np.where(avail, 1.0, 0.0)
    x = plant.pack(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(n))
    steps = int(round(t_end / SLEW_DT))
    sub_dt = SLEW_DT / SLEW_SUBSTEPS
    no_torque = np.zeros(3)
    err = np.zeros(steps + 1)
    peak_u = peak_h = off_axis = 0.0
    axis = None
    for k in range(steps + 1):
        q, w, h = x[0:4], x[4:7], x[7:7 + n]
        torque_B, e, _ = controller.command(q, w, plant.W @ h)
        err[k] = math.degrees(float(np.linalg.norm(e)))
        if axis is None:
            axis = -e / np.linalg.norm(e)
        off_axis = max(off_axis, float(np.linalg.norm(w - (w @ axis) * axis)))
        peak_h = max(peak_h, float(np.max(np.abs(plant.relative_speeds(w, h))
                                          / plant.speed_limit)))
        if k == steps:
            break
        u = np.asarray(allocate(torque_B), dtype=float)
        peak_u = max(peak_u, peak(u, plant.array))
        for _ in range(SLEW_SUBSTEPS):
            ua = plant.applied_torque(u, plant.relative_speeds(x[4:7], x[7:7 + n]),
                                      effectiveness)
            x = plant.rk4(x, sub_dt, ua, no_torque)
    t = np.arange(steps + 1) * SLEW_DT
    above = np.nonzero(err >= SLEW_DONE_DEG)[0]
    t_done = math.inf if above.size and above[-1] == steps else (
        float(t[above[-1] + 1]) if above.size else 0.0)
    below_1 = np.nonzero(err < 1.0)[0]
    return {'t': t_done, 't_1deg': float(t[below_1[0]]) if below_1.size else math.inf,
            'peak_u': peak_u, 'peak_h': peak_h, 'final_deg': float(err[-1]),
            'off_axis_deg_s': math.degrees(off_axis)}


def part_c(bsk, array: WheelArray, cfg: dict, markdown: bool) -> None:
    """Slew time with our L-inf allocation and with rwMotorTorque (clipped / scaled)."""
    small = ', '.join(f'{x:g}' for x in np.diag(SC_INERTIA))
    proj_sc = scenarios.Scenario(name='bench_basilisk')
    proj_inertia = np.asarray(proj_sc.inertia_B, dtype=float)
    proj = ', '.join(f'{x:g}' for x in np.diag(proj_inertia))
    gains = '; '.join(f'{name}: k_p = {g.k_p:g}, k_d = {g.k_d:g} 1/s, torque_margin = '
                      f'{g.torque_margin:g}, momentum_margin = {g.momentum_margin:g}'
                      for name, g in (('default', DEFAULT_GAINS), ('stiff', STIFF_GAINS)))
    small_plant = bench_plant(array, WHEEL_JS, SC_INERTIA)
    cases = [('small, default', small_plant, SC_INERTIA, DEFAULT_GAINS, 200.0),
             ('small, stiff', small_plant, SC_INERTIA, STIFF_GAINS, 200.0),
             ('project, default', bench_plant(proj_sc.array, proj_sc.wheel_inertia, proj_inertia,
                                              proj_sc.friction()), proj_inertia, DEFAULT_GAINS,
              600.0)]
    if not cfg['project_slews']:
        cases = cases[:2]
    table = Table(
        f'(c) Rest-to-rest {math.degrees(SLEW_ANGLE):.0f} deg slew: time to '
        f'{SLEW_DONE_DEG} deg and to 1 deg [s]',
        ['config', 'spacecraft, gains', 'tuned for', 'allocation', f'{SLEW_DONE_DEG} deg',
         'ratio', '1 deg', 'ratio', 'cmd peak', 'peak speed', 'off-axis rate'],
        notes=['Plant and slew law: rw_allocator.sim (Plant, SlewController), eigen-axis '
               'rate-limited PD: omega_ref = -e_hat min(k_p |e|, omega_max, '
               'sqrt(2 alpha_max |e|)),',
               'torque_B = I_B k_d (omega_ref - omega) + omega x (I_B omega + W h); omega_max '
               '= momentum_margin x momentum capacity, alpha_max = torque_margin x torque',
               'capacity of the law the controller is tuned for, along I_B e. Gains: '
               f'{gains}.',
               '"linf": one controller for every allocation; "l2": the same law retuned to the '
               'pseudo-inverse capability (what a Basilisk user would tune).',
               f'Spacecraft: small = I_B diag({small}) kg m^2, Js = {WHEEL_JS} kg m^2, no '
               'friction (torque-limited); project = the default spacecraft of',
               f'rw_allocator.sim.scenarios (I_B diag({proj}) kg m^2, Js = '
               f'{proj_sc.wheel_inertia:g} kg m^2, its wheel friction; momentum-limited). '
               f'{1 / SLEW_DT:.0f} Hz zero-order hold, RK4 ({SLEW_SUBSTEPS} substeps);',
               "the plant limits every motor as Basilisk's wheel model does (Plant."
               'applied_torque: u_max = tau_max, Omega_max = h_max / Js). per-wheel clip: '
               'rwMotorTorque output as is, each',
               'wheel then limited at u_max (what the Basilisk reactionWheelStateEffector '
               'applies); scaled along dir.: rwMotorTorque output times 1 / max(1, '
               'max|u|/tau_max)',
               '(an L2 law that saturates like ours). ratio: to our row above it. cmd peak: '
               'max|u_k|/tau_max of the allocation before the motor limit; peak speed:',
               'max |Omega_k| / (h_max / Js); off-axis rate: max |omega - (omega . e) e|; '
               f'times: the error stays below {SLEW_DONE_DEG} deg (resp. first falls below',
               '1 deg) from then on, as SimResult.slew_time.'])
    axes_rows = []
    for name, avail in configs(array):
        ours = Ours(array, avail)
        rwm = BasiliskRwMotorTorque(bsk, array, avail)

        def scaled(lr, rwm=rwm):
            u = rwm(lr)
            return u / max(1.0, peak(u, array))

        runs = [('linf', 'ours L-inf (AllocationStep)', lambda lr, o=ours: o(lr)[0]),
                ('linf', 'rwMotorTorque, per-wheel clip', rwm),
                ('linf', 'rwMotorTorque, scaled along dir.', scaled),
                ('l2', 'rwMotorTorque, per-wheel clip', rwm),
                ('l2', 'rwMotorTorque, scaled along dir.', scaled)]
        usable = array.subset(np.nonzero(avail)[0])
        for case, plant, inertia, g, t_end in cases:
            axis, d, cap, cap2 = slew_axis(array, avail, cfg['grid'], inertia)
            if case.endswith('default'):
                axes_rows.append((name, case.split(',')[0], axis, d, cap, cap2))
            target_q = quat_from_rotation_vector(SLEW_ANGLE * axis)
            ctrl = {law: SlewController(inertia, target_q, usable, law, gains=g)
                    for law in ('linf', 'l2')}
            base = None
            for law, label, fn in runs:
                res = slew(plant, avail, fn, ctrl[law], t_end)
                base = base or res
                table.add(name, case, law, label, f"{res['t']:.1f}",
                          f"{res['t'] / base['t']:.3f}", f"{res['t_1deg']:.1f}",
                          f"{res['t_1deg'] / base['t_1deg']:.3f}", f"{res['peak_u']:.2f}",
                          f"{res['peak_h']:.3f}", f"{res['off_axis_deg_s']:.3f} deg/s")
    for name, sc, axis, d, cap, cap2 in axes_rows:
        table.notes.append(f'{name}, {sc}: slew axis e = [{axis[0]:+.4f}, {axis[1]:+.4f}, '
                           f'{axis[2]:+.4f}], I_B e along [{d[0]:+.4f}, {d[1]:+.4f}, '
                           f'{d[2]:+.4f}]: torque capacity L-inf {cap:.4f}, L2 {cap2:.4f} N m '
                           f'({cap / cap2:.3f}x).')
    table.show(markdown)


# ---------------------------------------------------------------------- (d)
class BasiliskWheelPlant:
    """
    Basilisk's spacecraft hub with its ReactionWheelStateEffector, in one SimulationBaseClass task.

    One task of period ``dt`` holds the wheel effector (priority 2: its UpdateState reads the
    motor command and limits it, ConfigureRWRequests, with the wheel speeds of the last
    integration step) and the spacecraft (priority 1: RK4 over the period with that
    ``u_current`` held), as Basilisk's scenarioAttitudeFeedbackRW orders them. Balanced wheels,
    no friction, no external torque. The hub inertia is the spacecraft's plus the wheels' spin
    inertia ``Js g g^T`` (Basilisk's balanced-wheel hub carries it; our Plant's ``inertia_B``
    does not).
    """

    def __init__(self, bsk, array: WheelArray, limits: WheelLimits, inertia_B: np.ndarray,
                 speeds: np.ndarray, dt: float, updates: int = 1):
        """
        Build the simulation, wheels created with ``rwFactory.create('custom', ...)``.

        :param bsk: the modules from :func:`import_basilisk`
        :param array: the wheels (spin axes, u_max = tau_max)
        :param limits: :class:`WheelLimits` (max_speed -> Omega_max, power_limit -> P_max, inertia
            -> Js; min_torque -> u_min)
        :param inertia_B: spacecraft inertia without the wheels' spin inertia [kg m^2]
        :param speeds: initial wheel speeds relative to the body [rad/s], (n,)
        :param dt: command period [s]
        :param updates: task periods (effector updates, integration steps) per command
        """
        self.n = array.n
        self.dt = dt
        self.updates = updates
        self.wheel_inertia = limits.inertia
        self._ns = bsk.macros.sec2nano(dt / updates)
        self.sim = bsk.SimulationBaseClass.SimBaseClass()
        proc = self.sim.CreateNewProcess('dynProcess')
        proc.addTask(self.sim.CreateNewTask('dynTask', self._ns))
        self.sc = bsk.spacecraft.Spacecraft()
        self.sc.ModelTag = 'bench-sat'
        hub = np.asarray(inertia_B, dtype=float) + (
            array.axes.T * limits.inertia) @ array.axes
        self.sc.hub.IHubPntBc_B = hub.tolist()
        self.sc.hub.mHub = 100.0
        self.sc.hub.sigma_BNInit = [[0.0], [0.0], [0.0]]
        self.sc.hub.omega_BN_BInit = [[0.0], [0.0], [0.0]]
        factory = bsk.simIncludeRW.rwFactory()
        rpm = bsk.macros.RPM
        for k in range(self.n):
            opts = {'Js': float(limits.inertia[k]), 'u_max': float(limits.max_torque[k]),
                    'Omega': float(speeds[k]) / rpm, 'RWModel': bsk.messaging.BalancedWheels}
            if limits.max_speed[k] > 0:
                opts['Omega_max'] = float(limits.max_speed[k]) / rpm
            if limits.power_limit[k] > 0:
                opts['P_max'] = float(limits.power_limit[k])
            if limits.min_torque[k] > 0:
                opts.update(useMinTorque=True, u_min=float(limits.min_torque[k]))
            factory.create('custom', [float(x) for x in array.axes[k]], **opts)
        self.rw = bsk.reactionWheelStateEffector.ReactionWheelStateEffector()
        self.rw.ModelTag = 'bench-rw'
        factory.addToSpacecraft(self.sc.ModelTag, self.rw, self.sc)
        self.sim.AddModelToTask('dynTask', self.rw, 2)
        self.sim.AddModelToTask('dynTask', self.sc, 1)
        self._cmd = bsk.messaging.ArrayMotorTorqueMsgPayload()
        self._cmd.motorTorque = [0.0] * self.n
        self._cmd_msg = bsk.messaging.ArrayMotorTorqueMsg().write(self._cmd)
        self.rw.rwMotorCmdInMsg.subscribeTo(self._cmd_msg)
        self.sim.InitializeSimulation()
        self._tick = 0
        self._advance()

    def _advance(self) -> None:
        self.sim.ConfigureStopTime(self._tick * self._ns)
        self.sim.ExecuteSimulation()

    def read(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Read the state the last update wrote.

        :return: (q [x, y, z, w] from sigma_BN, omega_BN_B [rad/s], wheel speeds Omega [rad/s]
            from rwSpeedOutMsg, u_current [N m] of RWConfigLogMsg: the torque the wheels got
            over the last period)
        """
        st = self.sc.scStateOutMsg.read()
        sigma = np.array(st.sigma_BN, dtype=float)
        s2 = float(sigma @ sigma)
        q = np.concatenate([2.0 * sigma, [1.0 - s2]]) / (1.0 + s2)
        speeds = np.array(self.rw.rwSpeedOutMsg.read().wheelSpeeds[:self.n])
        u_cur = np.array([self.rw.rwOutMsgs[k].read().u_current for k in range(self.n)])
        return q, np.array(st.omega_BN_B, dtype=float), speeds, u_cur

    def apply(self, u_cmd: np.ndarray) -> None:
        """
        Write the motor torque command (ArrayMotorTorqueMsg) and run one task period.

        :param u_cmd: motor torques [N m], (n,)
        """
        self._cmd.motorTorque = [float(x) for x in u_cmd]
        self._cmd_msg.write(self._cmd, self._tick * self._ns)
        self._tick += 1
        self._advance()

    def hold(self, u_cmd: np.ndarray) -> np.ndarray:
        """
        Hold a motor torque command over one command period (``updates`` task periods).

        :param u_cmd: motor torques [N m], (n,)
        :return: ``u_current`` after each effector update [N m], (updates, n)
        """
        out = []
        for _ in range(self.updates):
            self.apply(u_cmd)
            out.append([self.rw.rwOutMsgs[k].read().u_current for k in range(self.n)])
        return np.array(out)


class OurWheelPlant:
    """The project's plant (rw_allocator.sim Plant) behind the interface of BasiliskWheelPlant."""

    def __init__(self, array: WheelArray, limits: WheelLimits, inertia_B: np.ndarray,
                 speeds: np.ndarray, dt: float, substeps: int = 1):
        """
        Build the plant at rest with the given wheel speeds.

        :param array: the wheels
        :param limits: :class:`WheelLimits` the plant applies (``Plant.applied_torque``:
            Basilisk's limiting)
        :param inertia_B: spacecraft inertia without the wheels' spin inertia [kg m^2]
        :param speeds: initial wheel speeds relative to the body [rad/s], (n,)
        :param dt: command period [s]
        :param substeps: RK4 steps per period (the command and its limiting are held)
        """
        self.plant = Plant(array, limits.inertia, inertia_B, limits=limits)
        self.wheel_inertia = limits.inertia
        self.dt = dt
        self.substeps = substeps
        self.x = self.plant.pack(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3),
                                 self.plant.absolute_momenta(np.zeros(3), speeds))
        self._u = np.zeros(array.n)

    def read(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return (q, omega_B, wheel speeds, applied torque of the last period), as Basilisk."""
        n = self.plant.n
        w, h = self.x[4:7], self.x[7:7 + n]
        return self.x[0:4].copy(), w.copy(), self.plant.relative_speeds(w, h), self._u.copy()

    def apply(self, u_cmd: np.ndarray) -> None:
        """
        Limit the command as Basilisk does at the update and integrate one period.

        :param u_cmd: motor torques [N m], (n,)
        """
        n = self.plant.n
        speeds = self.plant.relative_speeds(self.x[4:7], self.x[7:7 + n])
        self._u = self.plant.applied_torque(np.asarray(u_cmd, dtype=float), speeds)
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            self.x = self.plant.rk4(self.x, h, self._u, np.zeros(3))


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Angle between vectors row by row, accurate near 0.

    :param a: (N, 3)
    :param b: (N, 3)
    :return: (N,) [deg]
    """
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1),
                                 np.einsum('ij,ij->i', a, b)))


def closed_loop(plant, allocate, controller: SlewController, array: WheelArray,
                steps: int) -> Dict[str, np.ndarray]:
    """
    Run the slew law, an allocation and a plant for ``steps`` command periods.

    :param plant: :class:`BasiliskWheelPlant` or :class:`OurWheelPlant`
    :param allocate: callable (torque_B, wheel speeds) -> motor torque command u (n,)
    :param controller: the slew law
    :param array: the wheels (W)
    :param steps: number of periods
    :return: per tick: attitude error [deg], torque_B, u_cmd, u_applied (over the tick),
        speeds and omega_B at the tick start (one more row: the end state), q
    """
    n = array.n
    rec = {'err': np.zeros(steps + 1), 'torque': np.zeros((steps, 3)),
           'u_cmd': np.zeros((steps, n)), 'u_app': np.zeros((steps, n)),
           'speeds': np.zeros((steps + 1, n)), 'omega': np.zeros((steps + 1, 3)),
           'q': np.zeros((steps + 1, 4))}
    for k in range(steps + 1):
        q, w, speeds, u_prev = plant.read()
        if k:
            rec['u_app'][k - 1] = u_prev
        rec['speeds'][k], rec['omega'][k], rec['q'][k] = speeds, w, q
        h = plant.wheel_inertia * (speeds + array.axes @ w)
        torque_B, e, _ = controller.command(q, w, array.W @ h)
        rec['err'][k] = math.degrees(float(np.linalg.norm(e)))
        if k == steps:
            break
        u = np.asarray(allocate(torque_B, speeds), dtype=float)
        rec['torque'][k], rec['u_cmd'][k] = torque_B, u
        plant.apply(u)
    return rec


def direction_stats(rec: Dict[str, np.ndarray], array: WheelArray, limits: WheelLimits,
                    dt: float, bounded: BoundedAllocator, axis: np.ndarray) -> Dict[str, float]:
    """
    Compare commanded and delivered body torque tick by tick, against the current envelope.

    The current envelope of a tick is the zonotope of ``torque_bounds(limits, speeds, dt)`` at
    the tick's measured speeds; ``lambda`` (its gauge of the command) is computed the same way
    for every allocation, independently of it.

    :param rec: a :func:`closed_loop` record
    :param array: the wheels
    :param limits: the wheel limits
    :param dt: command period [s]
    :param bounded: the bounds-aware allocator of all wheels (for its gauge)
    :param axis: the slew axis (unit), body frame
    :return: tick counts, angles [deg], scale error, slew times [s], peak speed fraction,
        largest off-axis body rate [deg/s]
    """
    cmd = rec['torque']
    delivered = -rec['u_app'] @ array.W.T
    lam = np.array([bounded.gauge(-c, b.lo, b.hi) for c, b in zip(
        cmd, (torque_bounds(limits, s, dt) for s in rec['speeds'][:-1]))])
    live = np.linalg.norm(cmd, axis=1) > 1e-9
    inside = live & (lam <= 1.0)
    outside = live & (lam > 1.0)
    ang = angle_deg(cmd, delivered)
    with np.errstate(divide='ignore', invalid='ignore'):
        s_del = np.einsum('ij,ij->i', cmd, delivered) / np.einsum('ij,ij->i', cmd, cmd)
        s_exp = np.minimum(1.0, 1.0 / lam)
    changed = np.any(np.abs(rec['u_app'] - rec['u_cmd']) > 1e-12 * array.tau_max, axis=1)
    t = np.arange(len(rec['err'])) * dt
    above = np.nonzero(rec['err'] >= SLEW_DONE_DEG)[0]
    below_1 = np.nonzero(rec['err'] < 1.0)[0]
    return {
        'inside': int(inside.sum()), 'outside': int(outside.sum()),
        'ang_in': float(np.max(ang[inside], initial=0.0)),
        'ang_out': float(np.max(ang[outside], initial=0.0)),
        'ang_out_med': float(np.median(ang[outside])) if outside.any() else 0.0,
        'scale_err': float(np.max(np.abs(s_del - s_exp)[live], initial=0.0)),
        'changed': int(changed.sum()),
        't': math.inf if above.size and above[-1] == len(t) - 1 else (
            float(t[above[-1] + 1]) if above.size else 0.0),
        't_1deg': float(t[below_1[0]]) if below_1.size else math.inf,
        'peak_speed': float(np.max(np.abs(rec['speeds']) / limits.max_speed)),
        'off_axis': math.degrees(float(np.max(np.linalg.norm(
            rec['omega'] - np.outer(rec['omega'] @ axis, axis), axis=1)))),
    }


def plant_gap(a: Dict[str, np.ndarray], b: Dict[str, np.ndarray]) -> Dict[str, float]:
    """
    Largest differences between two closed-loop records (body rate, wheel speeds, attitude).

    :return: max |omega diff| [rad/s] and relative to max |omega|, the same for the wheel
        speeds [rad/s], and the largest attitude difference [deg]
    """
    dw = float(np.max(np.abs(a['omega'] - b['omega'])))
    ds = float(np.max(np.abs(a['speeds'] - b['speeds'])))
    rel = [quat_multiply(quat_conjugate(qa), qb) for qa, qb in zip(a['q'], b['q'])]
    dq = max(math.degrees(2.0 * math.atan2(float(np.linalg.norm(r[:3])), abs(float(r[3]))))
             for r in rel)
    return {'omega': dw, 'omega_rel': dw / float(np.max(np.abs(a['omega']))),
            'speeds': ds, 'speeds_rel': ds / float(np.max(np.abs(a['speeds']))), 'att': dq}


def power_limited_limits(array: WheelArray) -> WheelLimits:
    """Return the wheel limits of (d): u_max = tau_max, Omega_max, P_max, Js."""
    return WheelLimits.of(array.n, max_torque=array.tau_max, max_momentum=array.h_max,
                          inertia=WHEEL_JS, power_limit=D_POWER_LIMIT, max_speed=D_MAX_SPEED)


def part_d(bsk, array: WheelArray, markdown: bool) -> None:
    """Power- and speed-limited slew on Basilisk's wheel model: rwMotorTorque vs ours."""
    limits = power_limited_limits(array)
    speeds0 = D_SPEED_BIAS * D_SPEED_PATTERN
    axis = -np.linalg.solve(SC_INERTIA, array.axes[0])
    axis /= np.linalg.norm(axis)
    target_q = quat_from_rotation_vector(SLEW_ANGLE * axis)
    steps = int(round(D_T_END / D_DT))
    controller = SlewController(SC_INERTIA, target_q, array, 'linf', gains=DEFAULT_GAINS)
    bounded = BoundedAllocator(array)
    avail = [True] * array.n
    rwm = BasiliskRwMotorTorque(bsk, array, avail)
    ours = Ours(array, avail, limits=limits, dt=D_DT)
    static = Ours(array, avail, dt=D_DT)
    runs = [('Basilisk rwMotorTorque (L2)', lambda lr, s: rwm(lr)),
            ('ours L-inf, current bounds', lambda lr, s: ours(lr, s)[0]),
            ('ours L-inf, static bounds', lambda lr, s: static(lr, s)[0])]
    table = Table(
        f"(d) Power- and speed-limited {math.degrees(SLEW_ANGLE):.0f} deg slew on Basilisk's "
        'ReactionWheelStateEffector: commanded vs delivered body torque',
        ['allocation', 'plant', 'ticks in / out', 'max angle in [deg]', 'max angle out [deg]',
         'median angle out [deg]', 'max |s - min(1, 1/lambda)|', 'ticks limited by wheels',
         f'{SLEW_DONE_DEG} deg [s]', '1 deg [s]', 'max |Omega|/Omega_max',
         'off-axis rate [deg/s]'],
        notes=[f'Six wheels as in (a)-(c), u_max = {TAU_MAX} N m, Js = {WHEEL_JS} kg m^2, '
               f'Omega_max = {D_MAX_SPEED:g} rad/s, P_max = {D_POWER_LIMIT:g} W, no friction; '
               'start at rest with the null-space wheel speeds',
               '[' + ', '.join(f'{x:.0f}' for x in speeds0) + '] rad/s (wheel 1 near '
               'Omega_max, wheels 2, 4, 6 power-limited); spacecraft I_B diag(' + ', '.join(
                   f'{x:g}' for x in np.diag(SC_INERTIA)) + ') kg m^2 (+ Js g g^T in '
               "Basilisk's hub); slew axis -I_B^-1 g_1 (wheel 1 driven",
               f'towards Omega_max); the slew law of (c) (default gains, tuned to the static '
               f'L-inf envelope); {1 / D_DT:.0f} Hz: one Basilisk task (wheel effector, '
               'spacecraft RK4) per command, the command held over the period.',
               'Delivered = -Gs u_current (RWConfigLogMsg of each wheel after the period); '
               'lambda = gauge of the command in the current envelope (zonotope of '
               'torque_bounds at the',
               'measured speeds, BoundedAllocator.gauge), "in": lambda <= 1; s = delivered '
               'along the command / |command|. ticks limited by wheels: the wheel model '
               'changed a command',
               '(u_current != u_cmd); max |Omega|/Omega_max slightly above 1: the bounds hold '
               "the wheel within Omega_max, the body's acceleration (g . domega/dt) adds the "
               'rest,',
               'after which both wheel models refuse outward torque. "ours L-inf, static '
               'bounds": the step with limits=None (tau_max and h_max only). '
               'Plant "ours": rw_allocator.sim Plant (RK4, one step per period, '
               "Plant.applied_torque: Basilisk's limiting, with the same WheelLimits)."])
    gaps = Table(
        "(d) The same closed loops on our plant: largest difference to Basilisk's trajectory",
        ['allocation', 'max |d omega| [rad/s]', 'relative', 'max |d Omega| [rad/s]',
         'relative', 'max attitude diff [deg]', 'RK4 dt vs dt/2: |d omega|', '|d Omega|',
         'attitude [deg]'],
        notes=['Both integrate the same equations (hub + balanced wheels, u_current held) '
               'with RK4 at the same step, Basilisk in MRPs and (omega, Omega), ours in a '
               'quaternion and (omega, J (Omega + g . omega)).',
               'Last three columns: our plant at dt against two RK4 steps of dt/2 per period, '
               "the integrator's own error on this run, for scale. Relative: to max |omega| "
               'resp. max |Omega|',
               'of the Basilisk run.'])
    for label, fn in runs:
        bsk_plant = BasiliskWheelPlant(bsk, array, limits, SC_INERTIA, speeds0, D_DT)
        rec_b = closed_loop(bsk_plant, fn, controller, array, steps)
        rec_o = closed_loop(OurWheelPlant(array, limits, SC_INERTIA, speeds0, D_DT), fn,
                            controller, array, steps)
        rec_h = closed_loop(OurWheelPlant(array, limits, SC_INERTIA, speeds0, D_DT, 2), fn,
                            controller, array, steps)
        for plant, rec in (('Basilisk', rec_b), ('ours', rec_o)):
            st = direction_stats(rec, array, limits, D_DT, bounded, axis)
            table.add(label, plant, f"{st['inside']} / {st['outside']}", f"{st['ang_in']:.1e}",
                      f"{st['ang_out']:.1e}", f"{st['ang_out_med']:.1e}",
                      f"{st['scale_err']:.1e}", st['changed'], f"{st['t']:.1f}",
                      f"{st['t_1deg']:.1f}", f"{st['peak_speed']:.4f}",
                      f"{st['off_axis']:.3f}")
        g, gh = plant_gap(rec_b, rec_o), plant_gap(rec_o, rec_h)
        gaps.add(label, f"{g['omega']:.1e}", f"{g['omega_rel']:.1e}", f"{g['speeds']:.1e}",
                 f"{g['speeds_rel']:.1e}", f"{g['att']:.1e}", f"{gh['omega']:.1e}",
                 f"{gh['speeds']:.1e}", f"{gh['att']:.1e}")
    table.show(markdown)
    gaps.show(markdown)


E_DT = 10.0            #: (e) command period [s] (0.1 Hz)
E_JS = 0.02            #: (e) wheel spin inertia [kg m^2] (the shipped real wheels')
E_POWER_LIMIT = 15.0   #: (e) P_max [W]
E_MAX_SPEED = 190.0    #: (e) Omega_max [rad/s]


def part_e(bsk, array: WheelArray, cfg: dict, rng: np.random.Generator, markdown: bool) -> None:
    """Wheels driven through zero within a slow command period, on Basilisk's effector."""
    limits = WheelLimits.of(array.n, max_torque=array.tau_max, max_momentum=array.h_max,
                            inertia=E_JS, power_limit=E_POWER_LIMIT, max_speed=E_MAX_SPEED)
    hub = SC_INERTIA * 1e4                 # the body barely turns: the wheels alone
    cases = max(10, cfg['commands'] // 50)
    draws = [(rng.uniform(-3.0, 3.0, array.n),
              unit_vectors(1, rng)[0] * rng.uniform(0.3, 1.2)) for _ in range(cases)]
    rwm = BasiliskRwMotorTorque(bsk, array, [True] * array.n)
    ours = Ours(array, [True] * array.n, wheel_inertia=E_JS, limits=limits, dt=E_DT)
    runs = [('Basilisk rwMotorTorque (L2)', lambda lr, w: rwm(lr)),
            ('ours L-inf, current bounds', lambda lr, w: ours(lr, w)[0])]
    table = Table(
        f'(e) Wheels near zero speed, one command held for {E_DT:g} s '
        f'({1 / E_DT:g} Hz): commands the effector changed within the period',
        ['allocation', 'effector updates / command', 'commands', 'changed', 'impulse lost max',
         'max |Omega| / Omega_max', 'max |u Omega| / P_max'],
        notes=[f'Six wheels as in (a), u_max = {TAU_MAX} N m, Js = {E_JS} kg m^2, P_max = '
               f'{E_POWER_LIMIT:g} W, Omega_max = {E_MAX_SPEED:g} rad/s; wheels start at '
               'uniform(-3, 3) rad/s, commands of 0.3 to 1.2 N m (about the envelope) in random '
               'directions; '
               'hub inertia 1e4 x that of (c) (body motion negligible).',
               'changed: an effector update gave u_current != u_cmd (1e-9 relative); impulse '
               'lost: 1 - (delivered . commanded) / |commanded|^2 of the wheel impulses over '
               'the period; |u Omega| at the updates.'])
    for updates in (1, 10):
        for label, allocate in runs:
            changed, lost, speed, power = 0, 0.0, 0.0, 0.0
            for speeds0, torque_B in draws:
                plant = BasiliskWheelPlant(bsk, array, limits, hub, speeds0, E_DT, updates)
                omega = plant.read()[2]
                u = np.asarray(allocate(torque_B, omega), dtype=float)
                u_cur = plant.hold(u)
                changed += int(np.any(np.abs(u_cur - u) > 1e-9 * np.abs(u).max()))
                given = u_cur.mean(axis=0)
                if u.any():
                    lost = max(lost, 1.0 - float(given @ u) / float(u @ u))
                end = plant.read()[2]
                speed = max(speed, float(np.max(np.abs(end))) / E_MAX_SPEED)
                power = max(power, float(np.max(np.abs(u_cur[-1] * end))) / E_POWER_LIMIT)
            table.add(label, updates, cases, changed, f'{lost:.3f}', f'{speed:.4f}',
                      f'{power:.4f}')
    table.show(markdown)


# ---------------------------------------------------------------------- main
def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run the benchmark.

    :param argv: command-line arguments (default ``sys.argv[1:]``)
    :return: exit status (0, also when Basilisk is missing)
    """
    args = parse_args('rw_allocator L-inf beside Basilisk rwMotorTorque / rwNullSpace', argv)
    bsk = import_basilisk()
    if bsk is None:
        return 0
    cfg = QUICK if args.quick else FULL
    lines = machine_report('Benchmark: rw_allocator L-inf vs Basilisk rwMotorTorque / '
                           'rwNullSpace', dict(cfg, seed=args.seed, quick=args.quick))
    lines.insert(2, f'Basilisk (bsk) {bsk.version}, build revision {bsk.revision}')
    print_report(lines, args.markdown)
    array = WheelArray.symmetric(N_WHEELS, ELEVATION_DEG, h_max=H_MAX, tau_max=TAU_MAX)
    rng = np.random.default_rng(args.seed)
    behaviour_checks(bsk, array, args.markdown)
    part_a(bsk, array, cfg, rng, args.markdown)
    part_b(bsk, array, cfg, rng, args.markdown)
    part_c(bsk, array, cfg, args.markdown)
    part_d(bsk, array, args.markdown)
    part_e(bsk, array, cfg, rng, args.markdown)
    return 0


if __name__ == '__main__':
    sys.exit(main())
