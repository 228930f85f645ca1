"""quadjax: a differentiable, batched quadrotor simulator in JAX.

Conventions: world frame z up (gravity along -z); body frame x forward,
y left, z up; quaternions scalar first (w, x, y, z), body to world; SI units
except rotor commands, whose unit is ``params.command_unit``.
"""

from quadjax import (
    control,
    distributed,
    dynamics,
    integrators,
    layouts,
    rotations,
    sysid,
    trajopt,
)
from quadjax._xla_cpu import compiler_options
from quadjax._xla_cpu import tune as tune_cpu
from quadjax.control import Controller, PIDGains, Setpoint, cascaded_pid, setpoint
from quadjax.integrators import Tableau
from quadjax.layouts import QUAD_PLUS, QUAD_X, Layout
from quadjax.model import (
    BodyState,
    EulerState,
    Model,
    State,
    attitude_quat,
    initial_state,
    to_quaternion_state,
    world_velocity,
)
from quadjax.params import (
    PRESETS,
    Params,
    broadcast_params,
    hover_command,
    make_params,
    preset,
    thrust_to_command,
    validate_params,
)
from quadjax.simulation import (
    GimbalLockError,
    SimulationWarning,
    rollout,
    rollout_controlled,
    shard_vehicles,
    simulate,
    specialize,
    step,
    vehicle_mesh,
)

__version__ = "0.1.0"

__all__ = [
    "BodyState",
    "Controller",
    "EulerState",
    "GimbalLockError",
    "Layout",
    "Model",
    "PIDGains",
    "PRESETS",
    "Params",
    "QUAD_PLUS",
    "QUAD_X",
    "Setpoint",
    "SimulationWarning",
    "State",
    "Tableau",
    "attitude_quat",
    "broadcast_params",
    "compiler_options",
    "cascaded_pid",
    "control",
    "distributed",
    "dynamics",
    "sysid",
    "trajopt",
    "hover_command",
    "initial_state",
    "integrators",
    "layouts",
    "make_params",
    "preset",
    "rollout",
    "rollout_controlled",
    "rotations",
    "setpoint",
    "shard_vehicles",
    "simulate",
    "specialize",
    "step",
    "thrust_to_command",
    "tune_cpu",
    "vehicle_mesh",
    "to_quaternion_state",
    "validate_params",
    "world_velocity",
]
