"""Pure-numpy core of mre_control: the MRE model, inverse model, observer and controllers.

Nothing under this package imports rclpy; the nodes are thin wrappers around it.
"""
from .controller import (
                         STRATEGIES,
                         ControllerParams,
                         ControllerState,
                         ControlOutput,
                         SwitchingController,
                         control_step,
                         controller_init,
)
from .errors import ParameterError
from .inverse import feasible_force_range, inverse_current
from .observer import HysteresisObserver, ObserverParams, observer_init, observer_step
from .params import PARAMETER_SETS, TABLE1_LITERAL_SI, TABLE1_MM, PlantParams, parameter_set
from .switching import switching_weight

__all__ = [
    'STRATEGIES', 'ControllerParams', 'ControllerState', 'ControlOutput',
    'SwitchingController', 'control_step', 'controller_init', 'ParameterError',
    'feasible_force_range', 'inverse_current', 'HysteresisObserver', 'ObserverParams',
    'observer_init', 'observer_step', 'PARAMETER_SETS', 'TABLE1_LITERAL_SI', 'TABLE1_MM',
    'PlantParams', 'parameter_set', 'switching_weight',
]
