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
Closed-loop simulator: rigid body with reaction wheels, slew controller, scenarios.

``dynamics`` (quaternions, :class:`Plant`, the default spacecraft) <- ``controller`` (slew
law) <- ``result`` (:class:`SimResult`, summary, its table, save/load) <- ``loop``
(:class:`Scenario`, :func:`simulate`) <- ``scenarios`` (the named library, ``apply_config``).
What ``sim_node`` publishes is named in :mod:`rw_allocator.runtime.topics` (``SIM_TOPICS``).
"""
