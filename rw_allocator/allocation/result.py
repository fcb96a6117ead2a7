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
What an allocation achieved: the result record of the distribution laws and its tolerances.

:class:`Allocation` holds a law's wheel values for one command or a batch, and computes what
a caller reads of them (achieved, unallocated, saturation, facet pair, envelope gauge) on
access.
"""

from __future__ import annotations

from dataclasses import dataclass
import sys
from typing import Tuple

import numpy as np

__all__ = ['Allocation', 'NEAR_BOUNDARY', 'SATURATION_TOL', 'Single', 'UTILIZATION_MAX']

#: A wheel whose |value| is within this fraction of its limit counts as saturated.
SATURATION_TOL = 1e-9

#: Above this utilization a saturated distribution is clipped to the limits (rounding only).
NEAR_BOUNDARY = 1.0 - 1e-6

#: Largest utilization reported: a command so far outside the envelope that its fraction
#: exceeds the float range reads as this (finite) value.
UTILIZATION_MAX = sys.float_info.max


@dataclass(slots=True)
class Allocation:
    """
    What an allocation achieved and what it could not (treat as read-only).

    Array fields have a leading batch axis N when the command was a batch (N, 3). The
    derived quantities (achieved, unallocated, saturation, facet pair) are computed on access,
    so the per-command cost is only what the caller reads.
    """

    law: str                     #: 'linf', 'l2' or 'blend'
    kind: str                    #: 'momentum' or 'torque'
    values: np.ndarray           #: (n,) wheel momenta [N m s] or torques [N m]
    command: np.ndarray          #: (3,) the vector asked for, W-space [N m s] or [N m]
    #: the law's own fraction of the command: the largest wheel fraction max_k |x_k| / L_k of
    #: its unscaled distribution (for L-inf the envelope gauge max_f |w_f . command|); above 1
    #: the law cannot deliver the command
    utilization: np.ndarray
    peak_fraction: np.ndarray    #: max_k |values_k| / L_k after any scaling (H0 / L)
    scale: np.ndarray            #: factor applied to the command (1, or < 1 when saturated)
    facet: np.ndarray            #: active facet pair of the envelope (index), -1 for L2
    facet_side: np.ndarray       #: +1 or -1: which of the two parallel facets, 0 for L2
    limits: np.ndarray           #: (n,) the limits used [N m s] or [N m]
    W: np.ndarray                #: (3, n) distribution matrix
    pair_table: np.ndarray       #: (F + 1, 2) ordered pair per facet (last row: none)
    projector: object = None     #: projector onto the reachable subspace, None at rank 3
    gauge: object = None         #: the allocator whose L-inf gauge envelope_utilization reads

    @property
    def envelope_utilization(self) -> np.ndarray:
        """
        Return the L-inf envelope gauge ``max_f |w_f . command|`` (computed on access).

        The same as :attr:`utilization` for the L-inf law; for L2 and blend it tells how far
        the command is from what any law could deliver.
        """
        if self.gauge is None or self.law == 'linf':
            return self.utilization
        return self.gauge.utilization(self.command)

    @property
    def achieved(self) -> np.ndarray:
        """Return W @ values, the vector the wheels deliver."""
        return self.values @ self.W.T

    @property
    def unallocated(self) -> np.ndarray:
        """Return command - achieved: what the wheels could not deliver."""
        return self.command - self.achieved

    @property
    def saturated(self) -> np.ndarray:
        """Return per wheel whether it sits at its limit (bool, (n,))."""
        return np.abs(self.values) >= self.limits * (1.0 - SATURATION_TOL)

    @property
    def facet_pair(self) -> np.ndarray:
        """
        Return the paper's ordered facet pair (i, j), 0-based, of the active facet.

        ``(-1, -1)`` for the L2 law and for zonogon facets of three or more coplanar wheels.
        """
        pairs = self.pair_table[self.facet]
        side = np.asarray(self.facet_side)
        if side.ndim == 0:
            return pairs[::-1].copy() if side < 0 else pairs.copy()
        pairs = pairs.copy()
        pairs[side < 0] = pairs[side < 0][:, ::-1]
        return pairs

    @property
    def margin(self) -> np.ndarray:
        """Return the distance to the envelope edge along the command, 1 - utilization."""
        return 1.0 - self.utilization

    @property
    def lost(self) -> np.ndarray:
        """Return the part of the command along axes the wheels cannot act on (rank < 3)."""
        if self.projector is None:
            return np.zeros_like(self.command)
        unit, lost = self._lost_scaled()
        # a lost part beyond the float range (up to sqrt 3 x float max) reads as float max
        with np.errstate(over='ignore'):
            return np.clip(lost * unit, -UTILIZATION_MAX, UTILIZATION_MAX)

    def _lost_scaled(self):
        """Return (each command's largest |component| or 1, the lost part in that unit)."""
        big = np.abs(self.command).max(axis=-1, keepdims=True)
        unit = np.where(big > 0.0, big, 1.0)
        c = self.command / unit
        return unit, c - c @ self.projector

    @property
    def within_envelope(self) -> np.ndarray:
        """
        Tell whether the wheels can deliver the whole command.

        True when the law's utilization is at most 1 (its own distribution fits the limits)
        and, for a rank-deficient array, no part of the command lies along a lost axis and the
        wheels deliver the rest to 1e-9 relative.
        """
        inside = self.utilization <= 1.0 + SATURATION_TOL
        if self.projector is None:
            return inside
        # rank-deficient: nothing along a lost axis, and no leakage out of the reachable
        # subspace (wheels off it by less than SPAN_TOL still act a little along it)
        # in units of each command's largest component: no norm overflows up to float max
        unit, lost_u = self._lost_scaled()
        c = self.command / unit
        size = 1e-9 * np.linalg.norm(c, axis=-1)
        lost = np.linalg.norm(lost_u, axis=-1)
        leak = np.linalg.norm(self.achieved / unit - c @ self.projector, axis=-1)
        return inside & (lost <= size) & (leak <= size)


#: A single-command result: (wheel values (n,), utilization, active facet pair (i, j)).
Single = Tuple[np.ndarray, float, Tuple[int, int]]
