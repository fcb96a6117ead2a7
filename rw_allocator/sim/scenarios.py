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
Named closed-loop scenarios for :func:`rw_allocator.sim.loop.simulate`.

Every scenario starts from the project's default spacecraft
(:mod:`rw_allocator.sim.dynamics`: the paper's six-wheel array, ``tau_max = 0.2 N m``,
``h_max = 4 N m s``, ``J = 0.02 kg m^2``, ``I_B = diag(1200, 1000, 800) kg m^2``) on
Basilisk's wheel model with small friction (viscous 5e-6 N m s/rad, Coulomb 1 mN m, no
Stribeck term) and the drive's speed limit at ``h_max / J`` (200 rad/s), a 10 Hz control loop
with two RK4 steps per period, and the default :class:`StepSettings` (L-inf, null-space gain
0.5 1/s); the allocation step gets the same wheel limits and friction model. With these
numbers the body rate limit is about 0.01 rad/s, so a 90 deg slew takes about three minutes of
simulated time and a few seconds of wall time.

The wheel-limit scenarios: ``power_limited`` (12 W motor power limit), ``near_max_speed``
(max_speed 150 rad/s, wheels started at up to 145 rad/s in the null space), both without
friction so that only the limits act, and ``friction`` (Coulomb, Stribeck and viscous
friction with the feed-forward on).

:func:`get_scenario` returns a scenario with the law and any field replaced; fields of
:class:`StepSettings` (``null_gain``, ``min_speed_separation``, ...) and of
:class:`SlewGains` (``k_p``, ``momentum_margin``, ...) can be overridden by name too.
:func:`apply_config` puts a scenario on the wheels and settings of a node configuration.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.envelope import Envelope
from rw_allocator.control.step import StepSettings
from rw_allocator.geometry.linalg import null_space
from rw_allocator.sim.controller import SlewGains
from rw_allocator.sim.dynamics import (
    default_array, ELEVATION_DEG, H_MAX, INERTIA_B, TAU_MAX, WHEEL_INERTIA)
from rw_allocator.sim.loop import Scenario, WheelFailure


def _unit(v: Sequence[float]) -> Tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    a = a / np.linalg.norm(a)
    return (float(a[0]), float(a[1]), float(a[2]))


# ---------------------------------------------------------------------- the library
def _slew(name: str, angle: float, axis, duration: float, what: str, **kw) -> Scenario:
    return Scenario(name=name, description=f'rest-to-rest {angle:g} deg slew about {what}',
                    slew_axis_B=_unit(axis), slew_angle_deg=angle, duration=duration, **kw)


def _worst_axis() -> Tuple[float, float, float]:
    """Slew axis whose wheel momentum I_B e lies along the envelope's weakest direction."""
    d = Envelope(default_array(), 'momentum').worst_direction
    return _unit(np.linalg.solve(np.asarray(INERTIA_B), d))


def _slew90_wheel6_fails() -> Scenario:
    return Scenario(
        name='slew90_wheel6_fails',
        description='90 deg slew about [1, 1, 1]; wheel 6 (index 5) fails half-way (t = 95 s, '
                    'error about 45 deg) and the allocator continues on the other five',
        slew_axis_B=_unit((1.0, 1.0, 1.0)), slew_angle_deg=90.0, duration=330.0,
        failures=(WheelFailure(time=95.0, wheel=5),))


def _momentum_buildup() -> Scenario:
    return Scenario(
        name='momentum_buildup',
        description='attitude hold against a constant 0.04 N m disturbance: the wheels '
                    'absorb its momentum until they saturate (no unloading)',
        slew_angle_deg=0.0, duration=400.0,
        disturbance_B=tuple(0.04 * np.asarray(_unit((1.0, 0.5, -0.3)))))


def _separation() -> Scenario:
    return Scenario(
        name='slew90_separation',
        description='90 deg slew about [1, 1, 1] from wheels at rest with '
                    'min_speed_separation 10 rad/s and zero_speed_band 15 rad/s (avoid): the '
                    'null space spreads the wheels and keeps them out of the band',
        slew_axis_B=_unit((1.0, 1.0, 1.0)), slew_angle_deg=90.0, duration=330.0,
        settings=StepSettings(min_speed_separation=10.0, zero_speed_band=15.0))


#: The limit scenarios run without friction (Basilisk's default), so that what turns the body
#: torque is the limits alone; the ``friction`` scenario has friction.
_NO_FRICTION = {'coulomb_friction': 0.0, 'viscous_friction': 0.0}


def _power_limited() -> Scenario:
    return Scenario(
        name='power_limited',
        description='90 deg slew about [1, 1, 1] with a 12 W motor power limit: above 60 '
                    'rad/s a wheel gives less than tau_max (P / |Omega|), so the braking is '
                    'power-limited; the allocator keeps the torque on the eigen-axis within '
                    'the bounds',
        slew_axis_B=_unit((1.0, 1.0, 1.0)), slew_angle_deg=90.0, duration=420.0,
        power_limit=12.0, **_NO_FRICTION)


def _near_max_speed_start() -> Tuple[float, ...]:
    """Wheel speeds in null(W) of the default array, the fastest at 145 rad/s."""
    v = null_space(default_array().W)[:, 0]
    return tuple(float(x) for x in 145.0 * v / np.max(np.abs(v)))


def _near_max_speed() -> Scenario:
    return Scenario(
        name='near_max_speed',
        description='30 deg slew about body z with max_speed 150 rad/s, the wheels started '
                    'in the null space with the fastest at 145 rad/s: the wheels near the '
                    'limit may only slow down, the others take the torque',
        slew_axis_B=(0.0, 0.0, 1.0), slew_angle_deg=30.0, duration=200.0, max_speed=150.0,
        initial_wheel_speeds=_near_max_speed_start(), **_NO_FRICTION)


def _friction() -> Scenario:
    return Scenario(
        name='friction',
        description='90 deg slew about [1, 1, 1] from wheels at rest with strong bearing '
                    'friction (Coulomb 2 mN m, static 4 mN m at the Stribeck speed 2 rad/s, '
                    'viscous 2e-5 N m s/rad) and the friction feed-forward on',
        slew_axis_B=_unit((1.0, 1.0, 1.0)), slew_angle_deg=90.0, duration=330.0,
        coulomb_friction=2e-3, static_friction=4e-3, stribeck_speed=2.0,
        viscous_friction=2e-5, settings=StepSettings(friction_feedforward=True))


def _null_space_settle() -> Scenario:
    return Scenario(
        name='null_space_settle',
        description='attitude hold, wheels started off the L-inf distribution of their own '
                    'total momentum: the Fig. 6 tachometer loop drives them to it through '
                    'the null space without torquing the body',
        slew_angle_deg=0.0, duration=30.0,
        initial_wheel_speeds=(150.0, -50.0, 80.0, 20.0, -120.0, 60.0))


_FACTORIES: Dict[str, Callable[[], Scenario]] = {
    'slew30_z': lambda: _slew('slew30_z', 30.0, (0, 0, 1), 150.0, 'body z'),
    'slew90_x': lambda: _slew('slew90_x', 90.0, (1, 0, 0), 300.0,
                              'body x (the symmetry axis: L2 reaches the L-inf capacity)'),
    'slew90_skew': lambda: _slew('slew90_skew', 90.0, (1, 1, 1), 330.0, '[1, 1, 1]'),
    'slew90_worst': lambda: _slew('slew90_worst', 90.0, _worst_axis(), 330.0,
                                  'the axis whose wheel momentum I_B e lies along the '
                                  "envelope's weakest direction"),
    'slew180_y': lambda: _slew('slew180_y', 180.0, (0, 1, 0), 450.0, 'body y'),
    'slew180_xz': lambda: _slew('slew180_xz', 180.0, (1, 0, 1), 560.0, '[1, 0, 1]'),
    'slew90_wheel6_fails': _slew90_wheel6_fails,
    'momentum_buildup': _momentum_buildup,
    'slew90_separation': _separation,
    'null_space_settle': _null_space_settle,
    'power_limited': _power_limited,
    'near_max_speed': _near_max_speed,
    'friction': _friction,
}

#: The rest-to-rest slews every law must complete.
STANDARD_SLEWS = ('slew30_z', 'slew90_x', 'slew90_skew', 'slew90_worst', 'slew180_y',
                  'slew180_xz')


def list_scenarios() -> List[str]:
    """
    Return the names of the scenarios, in library order.

    :return: names
    """
    return list(_FACTORIES)


def get_scenario(name: str, law: Optional[str] = None, blend_k: Optional[float] = None,
                 **overrides) -> Scenario:
    """
    Build a named scenario, optionally with another law and fields replaced.

    :param name: one of :func:`list_scenarios`
    :param law: ``'linf'``, ``'l2'`` or ``'blend'`` (default: the scenario's, L-inf)
    :param blend_k: blend factor for ``law='blend'`` (default: the settings' value)
    :param overrides: :class:`Scenario` fields, or :class:`StepSettings` / :class:`SlewGains`
        fields by name (e.g. ``duration=60``, ``null_gain=0``, ``k_p=0.1``)
    :return: the scenario
    :raises ValueError: unknown scenario (the message lists the known ones) or field
    """
    if name not in _FACTORIES:
        raise ValueError(f'unknown scenario {name!r}; known scenarios: '
                         f'{", ".join(_FACTORIES)}')
    sc = _FACTORIES[name]()
    own = {f.name for f in fields(Scenario)}
    step_f = {f.name for f in fields(StepSettings)}
    gain_f = {f.name for f in fields(SlewGains)}
    unknown = sorted(set(overrides) - own - step_f - gain_f)
    if unknown:
        raise ValueError(f'unknown scenario field(s) {unknown}; fields: '
                         f'{", ".join(sorted(own | step_f | gain_f))}')
    sc = replace(sc, **{k: v for k, v in overrides.items() if k in own})
    st = {k: v for k, v in overrides.items() if k in step_f and k not in own}
    if law is not None:
        st['law'] = law
    if blend_k is not None:
        st['blend_k'] = float(blend_k)
    if st:
        sc = replace(sc, settings=replace(sc.settings, **st))
    gn = {k: v for k, v in overrides.items() if k in gain_f and k not in own}
    if gn:
        sc = replace(sc, gains=replace(sc.gains, **gn))
    return sc


def apply_config(scenario: Scenario, config) -> Scenario:
    """
    Run a scenario on the wheels and allocator settings of a node configuration.

    Takes the array, wheel inertias, enabled flags, control rate, wheel limits (min_torque,
    power_limit, max_speed; 0 = none) and friction coefficients of an ``AllocatorConfig``
    (from ``rw_allocator.config.params_file.load_config``) and its step settings, all of them,
    through the one mapping ``AllocatorConfig.step_settings()``; the spacecraft, manoeuvre,
    events, tachometer model and the friction's limit-cycle speed (a numerical choice of the
    simulator) stay.

    :param scenario: the scenario
    :param config: an ``AllocatorConfig``
    :return: the scenario on the configured wheels
    :raises ValueError: when a scheduled failure names a wheel the configuration lacks
    """
    array = config.array()
    n = array.n
    bad = [f.wheel for f in scenario.failures if not 0 <= f.wheel < n]
    if bad:
        raise ValueError(f'scenario {scenario.name!r} fails wheel(s) {bad}, the configuration '
                         f'has wheels 0..{n - 1}')
    speeds = scenario.initial_wheel_speeds
    if speeds is not None and len(speeds) != n:
        speeds = None
    lim, fr = config.wheel_limits, config.friction
    return replace(scenario, array=array, wheel_inertia=_values(config.inertia),
                   enabled=tuple(bool(x) for x in config.enabled),
                   settings=config.step_settings(), dt=1.0 / float(config.control_rate_hz),
                   initial_wheel_speeds=speeds, min_torque=_values(lim.min_torque),
                   power_limit=_values(lim.power_limit), max_speed=_values(lim.max_speed),
                   coulomb_friction=_values(fr.coulomb), static_friction=_values(fr.static),
                   stribeck_speed=_values(fr.stribeck_speed),
                   viscous_friction=_values(fr.viscous))


def _values(a) -> Tuple[float, ...]:
    return tuple(float(x) for x in a)


__all__ = [
    'ELEVATION_DEG', 'H_MAX', 'INERTIA_B', 'STANDARD_SLEWS', 'Scenario', 'TAU_MAX',
    'WHEEL_INERTIA', 'WheelFailure', 'apply_config', 'default_array', 'get_scenario',
    'list_scenarios',
]
