"""Exception hierarchy of the core.

Every error raised on purpose by :mod:`fleet_core` derives from
:class:`FleetError`, and each one also derives from the built-in exception a
caller would naturally catch (``ValueError`` for bad values), as in
python-control.
"""

from __future__ import annotations

from collections.abc import Sequence


class FleetError(Exception):
    """Base class of every error raised on purpose by fleet_core."""


class ShapeError(FleetError, ValueError):
    """An array argument has the wrong shape or non-finite entries."""


class GraphError(FleetError, ValueError):
    """A communication graph violates the assumptions of Section II."""


class QuantizerError(FleetError, ValueError):
    """A quantizer was given invalid parameters or an invalid memory state."""


class TrajectoryError(FleetError, ValueError):
    """A leader trajectory was given invalid parameters."""


class ParameterError(FleetError, ValueError):
    """A flat ROS parameter set (fleet_core.params) is inconsistent; names the parameter."""


class PlantError(FleetError, ValueError):
    """A state sample of an outside plant (fleet_core.odometry) cannot be read as eta, v."""


class RequirementError(FleetError, ValueError):
    """A requirement (an STL formula, fleet_core.requirements) does not parse, or names what does not exist."""


class DivergenceError(FleetError, ArithmeticError):
    """The closed loop diverged: a state left the floats, or a quantizer's levels ran out."""


class ScenarioError(FleetError, ValueError):
    """A scenario file is invalid.

    ``problems`` lists every ``(field_path, reason)`` found, so that a user
    fixes the whole file in one go instead of one error per run.
    """

    def __init__(self, source: str, problems: Sequence[tuple[str, str]]) -> None:
        self.source = source
        self.problems = list(problems)
        lines = [f"{path}: {reason}" for path, reason in self.problems]
        super().__init__(f"invalid scenario {source}:\n  " + "\n  ".join(lines))
