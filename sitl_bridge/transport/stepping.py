"""The control step split in its two halves, for the processes on either side of the link.

The halves live in :mod:`sitl_bridge.runner` (:class:`~sitl_bridge.runner.ControlHalf`,
:class:`~sitl_bridge.runner.SimHalf`), where :class:`~sitl_bridge.runner.ScenarioLoop`
chains them in one process: the autopilot process runs the controller half per
HIL_STATE_QUATERNION and the simulator process the simulator half per
HIL_ACTUATOR_CONTROLS, so the in-process trace and the lockstep MAVLink trace are the same
numbers.
"""

from __future__ import annotations

from sitl_bridge.runner import ControlHalf, SimHalf, step_index

__all__ = ["ControlHalf", "SimHalf", "step_index"]
