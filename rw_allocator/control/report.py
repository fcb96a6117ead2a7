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
What one tick of the allocation step did and could not do: :class:`StepReport`, built here.

The saturation codes, the report record and :class:`ReportBuilder`, which holds the
configure-time constants a report needs (limits with their margins, enabled wheels, the
momentum envelope) so that building one per tick is a few array operations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

#: Saturation codes of :attr:`StepReport.saturation`.
SAT_NONE, SAT_TORQUE, SAT_MOMENTUM, SAT_DISABLED = 0, 1, 2, 3
SATURATION_NAMES = ('none', 'torque_limit', 'momentum_limit', 'disabled')


@dataclass(slots=True)
class StepReport:
    """
    Everything one tick did and could not do (all per-wheel arrays in configured order).

    Treat as read-only (a plain slotted dataclass: it is built on every tick).
    """

    wheel_torques: np.ndarray             #: motor torque commands u [N m], (n,)
    momentum_commands: Optional[np.ndarray]   #: wheel momentum commands [N m s] (momentum mode)
    speed_commands: Optional[np.ndarray]      #: wheel speed commands h / J [rad/s]
    #: commanded body torque [N m]; in momentum mode the rate torque ``-W dh/dt`` the momentum
    #: law asked for, before the torque limits
    torque_B: np.ndarray
    achieved_torque_B: np.ndarray         #: -W u [N m]
    unallocated_torque_B: np.ndarray      #: torque_B - achieved_torque_B [N m]
    #: the torque law's own fraction of the command: its largest unscaled wheel fraction
    #: max_k |u_k| / tau_max_k (for L-inf the torque-envelope gauge; in momentum mode that of
    #: the rate torque, capped at the float maximum); above 1 the command was scaled back along
    #: its direction and the rest is unallocated
    torque_utilization: float
    momentum_utilization: float           #: momentum-envelope fraction of the wheels' momentum
    active_facet: Tuple[int, int]         #: torque facet pair (0-based), (-1, -1) if none
    saturation: np.ndarray                #: per wheel SAT_* code
    null_space_torque: np.ndarray         #: feedback torque, in null(W) [N m], (n,)
    null_space_scale: float               #: factor applied to the feedback for torque limits
    min_speed_separation: float           #: smallest |speed_i - speed_j|, enabled [rad/s]
    wheels_in_zero_band: Tuple[int, ...]  #: enabled wheels with |speed| < zero_speed_band
    separation_ok: bool                   #: the momentum target met separation and band
    blend_k_used: float                   #: blend factor the target needed (0: pure L-inf)
    time_to_saturation: float             #: shortest time for a wheel to reach h_max [s]
    tach_fresh: bool                      #: wheel speeds were used
    lost_axes: np.ndarray                 #: body axes the enabled wheels cannot act on
    mode: str                             #: 'torque', 'momentum' or 'idle'
    notes: Tuple[str, ...] = field(default=())   #: human-readable warnings
    #: L-inf torque-envelope gauge of the command, max_f |w_f . (-torque_B)|, whatever the law
    #: (equal to torque_utilization for L-inf; NaN when not computed)
    envelope_utilization: float = math.nan
    #: per-tick torque bounds of each wheel from its speed, power, speed and momentum limits
    #: (``+-max_torque`` without fresh speeds) [N m], (n,)
    lower_bounds: Optional[np.ndarray] = None
    upper_bounds: Optional[np.ndarray] = None
    #: which limit sets each side (``rw_allocator.control.wheel_limits.BOUND_*``), (n,)
    lower_bound_by: Optional[np.ndarray] = None
    upper_bound_by: Optional[np.ndarray] = None
    bounds_measured: bool = False         #: the bounds come from fresh wheel speeds
    #: gauge of the command in the current (shifted) torque envelope of the bounds: inside iff
    #: <= 1 (NaN when not computed)
    state_envelope_utilization: float = math.nan
    #: wheels whose bounds stop the command on the current envelope (when it is scaled back)
    limiting_wheels: Tuple[int, ...] = ()
    #: wheels whose torque sits at a power, speed or momentum bound tighter than max_torque
    bounded_wheels: Tuple[int, ...] = ()
    #: friction feed-forward included in wheel_torques [N m], (n,) (None: off)
    friction_torque: Optional[np.ndarray] = None
    #: norm of the part of the speed targets the null space cannot reach [rad/s] (NaN: the
    #: law's targets)
    target_projection_error: float = math.nan
    #: the fraction of the command delivered when the deadband holds wheels at 0 and the
    #: others cannot make it up (1: not held back); state_envelope_utilization is then the
    #: command's gauge in the bounds themselves, so a command inside them (<= 1) is not
    #: called unreachable: no distribution with every wheel at 0 or beyond min_torque was
    #: searched
    deadband_scale: float = 1.0

    @property
    def torque_margin(self) -> float:
        """Distance to the torque-envelope edge along the command, 1 - utilization."""
        return 1.0 - self.torque_utilization

    @property
    def envelope_margin(self) -> float:
        """Distance to the L-inf torque-envelope edge, 1 - envelope_utilization."""
        return 1.0 - self.envelope_utilization

    @property
    def state_envelope_margin(self) -> float:
        """Distance to the edge of the current torque envelope, 1 - its gauge."""
        return 1.0 - self.state_envelope_utilization

    @property
    def momentum_margin(self) -> float:
        """Distance to the momentum-envelope edge, 1 - utilization."""
        return 1.0 - self.momentum_utilization


class ReadingFigures:
    """
    What a report says of one wheel-speed reading, whatever the command (built once per reading).

    The speed separation and zero band, the momentum utilization of the measured momenta, the
    saturation codes the momenta and the enabled flags set, and each enabled wheel's headroom
    to h_max: every tick of the reading takes them from here.
    """

    __slots__ = ('separation', 'zero_band', 'momentum_utilization', '_codes', '_quiet',
                 '_tau_sat', '_room')

    def __init__(self, builder: 'ReportBuilder', speeds: Optional[np.ndarray],
                 h_meas: Optional[np.ndarray]):
        """
        Compute the figures of a reading.

        :param builder: the configuration's report builder
        :param speeds: measured speeds [rad/s], (n,) or None
        :param h_meas: measured wheel momenta [N m s], (n,) or None
        """
        self.separation, self.zero_band = builder.speed_figures(speeds)
        #: momentum-envelope fraction of h_meas (NaN without a reading)
        self.momentum_utilization = builder.momentum_utilization(h_meas)
        #: (wheel, h, room to h_max) of the enabled wheels: they can be driven outward
        self._room: List[Tuple[int, float, float]] = []
        #: per wheel: the code the momenta or the enabled flags set, None where u decides
        self._codes: List[Optional[int]] = builder.codes
        #: the codes of a tick with no wheel at its torque limit (read-only, shared)
        self._quiet: np.ndarray = builder.quiet
        if h_meas is not None:
            idx = builder.enabled_list_idx
            h = builder.enabled_of(h_meas.tolist())
            a = [abs(x) for x in h]
            room = [m - x for m, x in zip(builder.h_max_list, a)]
            self._room = list(zip(idx, h, [r if r > 0.0 else 0.0 for r in room]))
            at_limit = [k for k, x, m in zip(idx, a, builder.h_sat_list) if x >= m]
            if at_limit:
                codes = self._codes = list(self._codes)
                for k in at_limit:
                    codes[k] = SAT_MOMENTUM
                self._quiet = np.array([SAT_NONE if c is None else c for c in codes])
                self._quiet.setflags(write=False)
        self._tau_sat = builder.tau_sat_list

    def torque_limited(self, u: List[float]) -> List[int]:
        """
        Return the wheels at their torque limit, ``|u_k| >= tau_sat_k``.

        :param u: wheel torques [N m] as floats
        :return: their indices, ascending
        """
        return [k for k, (x, t) in enumerate(zip(u, self._tau_sat)) if abs(x) >= t]

    def saturation(self, at_torque: List[int]) -> np.ndarray:
        """
        Per-wheel saturation codes of a tick (disabled beats momentum beats torque).

        :param at_torque: the wheels at their torque limit (:meth:`torque_limited`)
        :return: (n,) SAT_* codes (the shared read-only array when no torque limit adds one)
        """
        if not at_torque:
            return self._quiet
        codes = self._codes
        hits = [k for k in at_torque if codes[k] is None]
        if not hits:
            return self._quiet
        sat = self._quiet.copy()
        for k in hits:
            sat[k] = SAT_TORQUE
        return sat

    def time_to_saturation(self, u: List[float]) -> float:
        """
        Shortest time for an enabled wheel driven outward to reach h_max at torque u.

        :param u: wheel torques [N m] as floats
        :return: [s] (inf if no wheel is driven outward, or without a reading)
        """
        best = math.inf
        for k, h, room in self._room:
            x = u[k]
            if x * h > 0.0:
                t = room / abs(x)                 # a subnormal torque: inf, never reached
                if t < best:
                    best = t
        return best


class ReportBuilder:
    """The report of a tick for one wheel configuration (configure once, build per tick)."""

    def __init__(self, h_max: np.ndarray, inertia: np.ndarray, enabled: np.ndarray,
                 tau_sat: np.ndarray, h_sat: np.ndarray, zero_speed_band: float,
                 momentum_law=None, momentum_idx: Sequence[int] = ()):
        """
        Keep what every report needs.

        :param h_max: momentum limits [N m s], (n,)
        :param inertia: wheel spin inertia J [kg m^2], (n,)
        :param enabled: per-wheel availability, (n,) bool
        :param tau_sat: |u| at or above which a wheel counts as at its torque limit [N m]
        :param h_sat: |h| at or above which a wheel counts as at its momentum limit [N m s]
        :param zero_speed_band: the zero-speed band of the settings [rad/s]
        :param momentum_law: L-inf momentum allocator of the enabled wheels (None if none)
        :param momentum_idx: the enabled wheels' indices, in that allocator's order
        """
        self.h_max = h_max
        self.inertia = inertia
        self.enabled = enabled
        self.enabled_idx = np.nonzero(enabled)[0]
        self.tau_sat = tau_sat
        self.h_sat = h_sat
        self.zero_speed_band = zero_speed_band
        self.momentum_law = momentum_law
        self.momentum_idx = np.asarray(momentum_idx, dtype=int)
        self._momentum_all = np.array_equal(self.momentum_idx, np.arange(enabled.shape[0]))
        self.enabled_list = [bool(on) for on in enabled.tolist()]
        self.enabled_list_idx = self.enabled_idx.tolist()
        self._all_enabled = self.enabled_idx.size == enabled.shape[0]
        self.tau_sat_list = np.asarray(tau_sat, dtype=float).tolist()
        self.h_sat_list = self.enabled_of(np.asarray(h_sat, dtype=float).tolist())
        self.h_max_list = self.enabled_of(np.asarray(h_max, dtype=float).tolist())
        #: the saturation codes the enabled flags set (None where u or h decides), and those of
        #: a tick with no wheel at a limit (read-only, shared)
        self.codes: List[Optional[int]] = [None if on else SAT_DISABLED
                                           for on in self.enabled_list]
        self.quiet = np.array([SAT_NONE if c is None else c for c in self.codes])
        self.quiet.setflags(write=False)
        #: the figures of a tick without a reading
        self.no_reading = ReadingFigures(self, None, None)

    def figures(self, speeds: Optional[np.ndarray],
                h_meas: Optional[np.ndarray]) -> ReadingFigures:
        """
        Return the figures of a reading (see :class:`ReadingFigures`).

        :param speeds: measured speeds [rad/s], (n,) or None
        :param h_meas: measured wheel momenta [N m s], (n,) or None
        :return: the figures
        """
        if speeds is None and h_meas is None:
            return self.no_reading
        return ReadingFigures(self, speeds, h_meas)

    def enabled_of(self, values: List[float]) -> List[float]:
        """Return the enabled wheels' entries of a per-wheel list, in order."""
        return values if self._all_enabled else [values[k] for k in self.enabled_list_idx]

    def speed_figures(self, speeds: Optional[np.ndarray]) -> Tuple[float, Tuple[int, ...]]:
        """
        Smallest speed separation and the wheels in the zero band, over the enabled wheels.

        :param speeds: measured speeds [rad/s], (n,) or None
        :return: (separation [rad/s] (inf for fewer than two), wheel indices in the band)
        """
        sep = math.inf
        zero: Tuple[int, ...] = ()
        if speeds is None or not self.enabled_list_idx:
            return sep, zero
        values = self.enabled_of(speeds.tolist())
        w = sorted(values)
        if len(w) > 1:
            sep = min([b - a for a, b in zip(w, w[1:])])
            if sep == 0.0:
                # two equal speeds: the sign of the zero as numpy's sort orders them
                en = self.enabled_idx
                w = np.sort(speeds if en.size == speeds.shape[0] else speeds[en])
                sep = float((w[1:] - w[:-1]).min())
        band = self.zero_speed_band
        if band > 0.0:
            zero = tuple(k for k, v in zip(self.enabled_list_idx, values) if abs(v) < band)
        return sep, zero

    def momentum_utilization(self, h_meas: Optional[np.ndarray]) -> float:
        """
        Momentum-envelope fraction of the enabled wheels' measured momentum.

        :param h_meas: measured wheel momenta [N m s], (n,) or None
        :return: max_f |w_f . H| (NaN without a measurement or without enabled wheels)
        """
        if h_meas is None or self.momentum_law is None:
            return math.nan
        law = self.momentum_law
        h = h_meas if self._momentum_all else h_meas[self.momentum_idx]
        return float(law.utilization(law.array.W.dot(h)))

    def build(self, *, u: np.ndarray, ul: List[float], fig: ReadingFigures, torque_B, achieved,
              ff, u_ns, ns_scale, fresh, sep_ok, k_used, mode, notes, lost_axes, h_cmd, box,
              bounded_wheels: Tuple[int, ...], friction_torque: Optional[np.ndarray] = None,
              momentum_utilization: Optional[float] = None,
              unallocated: Optional[np.ndarray] = None,
              state_envelope_utilization: float = math.nan,
              limiting_wheels: Tuple[int, ...] = (),
              target_projection_error: float = math.nan,
              at_torque: Optional[List[int]] = None,
              deadband_scale: float = 1.0) -> StepReport:
        """
        Assemble the report of one tick.

        :param u: wheel torques [N m], (n,) (``ul`` the same as floats)
        :param fig: the figures of the tick's reading (:meth:`figures`)
        :param torque_B: commanded body torque [N m], (3,)
        :param achieved: body torque the wheels deliver, -W u [N m], (3,)
        :param ff: (torque utilization of the law, active facet pair, L-inf envelope gauge)
            of the feed-forward, or None
        :param u_ns: null-space feedback torque [N m], (n,)
        :param ns_scale: factor applied to the feedback
        :param fresh: the wheel speeds were used
        :param sep_ok: the momentum target met separation and zero band
        :param k_used: blend factor the target needed
        :param mode: 'torque', 'momentum' or 'idle'
        :param notes: warnings of this tick
        :param lost_axes: body axes the usable wheels cannot act on, (3 - rank, 3)
        :param h_cmd: wheel momentum commands [N m s] (momentum mode) or None
        :param box: the tick's bounds (``lo``, ``hi``, ``lo_by``, ``hi_by``, ``bounds``)
        :param bounded_wheels: wheels at a bound tighter than max_torque
        :param friction_torque: friction feed-forward included in u [N m] (None: off)
        :param momentum_utilization: override of the measured momentum's utilization
            (momentum mode reports the command's)
        :param unallocated: the torque not delivered [N m] (default torque_B - achieved; on
            control axes only their components)
        :param state_envelope_utilization: gauge of the command in the current envelope
        :param limiting_wheels: wheels whose bounds stop the command
        :param target_projection_error: see :attr:`StepReport.target_projection_error`
        :param at_torque: the wheels at their torque limit, when the caller has them
        :param deadband_scale: see :attr:`StepReport.deadband_scale`
        :return: the report
        """
        if momentum_utilization is None:
            momentum_utilization = fig.momentum_utilization
        util_t, facet, env = (0.0, (-1, -1), 0.0) if ff is None else ff
        if at_torque is None:
            at_torque = fig.torque_limited(ul)
        return StepReport(
            wheel_torques=u, momentum_commands=h_cmd,
            speed_commands=None if h_cmd is None else h_cmd / self.inertia,
            torque_B=torque_B, achieved_torque_B=achieved,
            unallocated_torque_B=torque_B - achieved if unallocated is None else unallocated,
            torque_utilization=util_t,
            momentum_utilization=float(momentum_utilization), active_facet=facet,
            saturation=fig.saturation(at_torque), null_space_torque=u_ns,
            null_space_scale=float(ns_scale), min_speed_separation=fig.separation,
            wheels_in_zero_band=fig.zero_band, separation_ok=bool(sep_ok),
            blend_k_used=float(k_used), time_to_saturation=fig.time_to_saturation(ul),
            tach_fresh=bool(fresh), lost_axes=lost_axes, mode=mode, notes=tuple(notes),
            envelope_utilization=float(env), lower_bounds=box.lo, upper_bounds=box.hi,
            lower_bound_by=box.lo_by, upper_bound_by=box.hi_by,
            bounds_measured=box.bounds.measured,
            state_envelope_utilization=state_envelope_utilization,
            limiting_wheels=limiting_wheels, bounded_wheels=bounded_wheels,
            friction_torque=friction_torque, target_projection_error=target_projection_error,
            deadband_scale=deadband_scale)
