"""User-facing error types shared by the builders and every command.

Each is printed by the CLI as one line with exit status 2 (bad input), never a traceback.
Scenario files have their own :class:`sitl_bridge.config.ScenarioError`, policies
:class:`sitl_bridge.policy.PolicyError`; both are caught the same way.
"""

from __future__ import annotations


class UsageError(Exception):
    """Bad input from the user (an unknown controller, a bad flag value); one line, exit 2."""
